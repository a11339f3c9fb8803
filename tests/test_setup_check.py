"""The suite's set-up check (tests/conftest.py): what it requires and what it reports missing."""
import pytest

from conftest import INSTALL, missing_distributions, required_distributions


def test_the_check_requires_the_project_its_dependencies_and_dev_extras():
    names = required_distributions()
    assert names[0] == "vtol-offboard"
    for n in ("pymavlink", "numpy", "mcap", "pytest", "pytest-timeout", "pytest-xdist", "hypothesis", "dask"):
        assert n in names, names
    assert missing_distributions(names) == []                       # this Python has them all
    assert missing_distributions(["numpy", "no-such-distribution-xyz"]) == ["no-such-distribution-xyz"]


def test_a_python_without_the_install_gets_one_clear_error(monkeypatch):
    """What pytest_addoption does in a Python that lacks the install: one UsageError (pytest
    exit 4, not a traceback per test file nor a silent exit 5) naming what is missing and what to run."""
    import conftest

    monkeypatch.setattr(conftest, "required_distributions", lambda: ["vtol-offboard", "no-such-distribution-xyz"])
    with pytest.raises(pytest.UsageError) as exc:
        conftest.pytest_addoption(None)
    assert "no-such-distribution-xyz" in str(exc.value) and INSTALL in str(exc.value)
    assert "vtol-offboard," not in str(exc.value)                  # only what is missing is named
