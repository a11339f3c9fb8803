"""Before collecting anything: is this Python the one the project was installed into?

`python -m pytest` in a Python without the install (`pip install -e ".[dev]"`, README) used to
stop with two dozen ModuleNotFoundError tracebacks, one per test file.  This says once what is
missing and what to run, and pytest exits with a usage error (code 4, never 0 or 5).
"""
from __future__ import annotations

import re
import sys
from importlib import metadata
from pathlib import Path

import pytest

PYPROJECT = Path(__file__).resolve().parent.parent / "pyproject.toml"
INSTALL = 'pip install -e ".[dev]"'


def required_distributions(pyproject: Path = PYPROJECT) -> list[str]:
    """The project itself, its dependencies and its dev extras, as distribution names."""
    try:
        import tomllib
    except ModuleNotFoundError:          # Python 3.10: only the project itself is checked
        return ["vtol-offboard"]
    with open(pyproject, "rb") as f:
        project = tomllib.load(f)["project"]
    reqs = list(project.get("dependencies", [])) + list(project.get("optional-dependencies", {}).get("dev", []))
    return [project["name"]] + [re.match(r"[A-Za-z0-9_.-]+", r).group(0) for r in reqs]


def missing_distributions(names) -> list[str]:
    out = []
    for name in names:
        try:
            metadata.distribution(name)
        except metadata.PackageNotFoundError:
            out.append(name)
    return out


def pytest_configure(config):
    missing = missing_distributions(required_distributions())
    if missing:
        raise pytest.UsageError(
            f"{sys.executable} lacks what the suite needs: {', '.join(missing)}. "
            f"Install the project into this Python first, from the repository root: {INSTALL} "
            f"(README, 'Set-up'), or run pytest with the Python you installed it into.")
