"""The README and the docs stay true: set-up commands as CI runs them, a README of at least a
page, no pointers to notes a user does not have, and no reference to a test or a line of code
that is not there.

Issue 10: a commit once emptied README.md and CI stayed green, because `.ci/run` hard-codes the
two set-up commands. These tests make that a red suite.
"""
from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
CI = ROOT / ".ci" / "run"

# A page: about 60 lines of text, about 4 kB. The README has to hold the install and test
# commands, SITL loopback, the companion computer and reviewing logs; none of that fits in less,
# and an emptied or truncated file (the 47d4c07 accident) falls far below both floors.
MIN_NONEMPTY_LINES = 60
MIN_BYTES = 4000

INSTALL = re.compile(r"^pip install\b")
PYTEST = re.compile(r"^(python -m )?pytest(\s|$)")

# The shared reference notes live outside the repository; a user of the project has none of them.
SHARED = re.compile(r"\.\./shared/|\b(?:FRAMES|ARDUPILOT|ARCHITECTURE|REAL_SITL)\.md\b|shared/paper/")
# bench/real_stacks.py looks for the prebuilt flight stacks in ../shared/real-sitl by default,
# and the README may say so; nothing else may point there.
SHARED_ALLOWED_FILES = {"bench/real_stacks.py"}
README_ALLOWED = "../shared/real-sitl"


def code_blocks(text: str):
    """(language, [lines]) for every fenced code block of a Markdown text."""
    blocks, lang, lines = [], None, None
    for line in text.splitlines():
        fence = re.match(r"^\s*```(\S*)", line)
        if fence and lines is None:
            lang, lines = fence.group(1), []
        elif fence:
            blocks.append((lang, lines))
            lang, lines = None, None
        elif lines is not None:
            lines.append(line)
    return blocks


def first_command(lines, pattern):
    for line in lines:
        cmd = re.split(r"\s+#", line.strip(), maxsplit=1)[0].strip()   # drop a trailing comment
        if pattern.match(cmd):
            return cmd
    return None


def ci_command(pattern):
    return first_command(CI.read_text().splitlines(), pattern)


def readme_command(pattern):
    """(command, language of its block) of the first matching line inside a code block."""
    for lang, lines in code_blocks(README.read_text()):
        cmd = first_command(lines, pattern)
        if cmd is not None:
            return cmd, lang
    return None, None


@pytest.mark.parametrize("what, pattern", [("install", INSTALL), ("test", PYTEST)], ids=["install", "test"])
def test_readme_setup_commands_are_exactly_what_ci_runs(what, pattern):
    expected = ci_command(pattern)
    assert expected, f".ci/run has no {what} command matching {pattern.pattern}"
    got, lang = readme_command(pattern)
    assert got == expected, (f"README's {what} command is {got!r}; .ci/run runs {expected!r}. "
                             f"Keep them identical (a newcomer copies the README).")
    assert lang == "sh", f"README's {what} command should be in a ```sh block, not ```{lang}"


def test_readme_is_at_least_a_page():
    text = README.read_text()
    nonempty = [line for line in text.splitlines() if line.strip()]
    size = len(text.encode())
    assert len(nonempty) >= MIN_NONEMPTY_LINES and size >= MIN_BYTES, (
        f"README.md has {len(nonempty)} non-empty lines and {size} bytes; a page is at least "
        f"{MIN_NONEMPTY_LINES} lines and {MIN_BYTES} bytes")


def _checked_files():
    yield README
    yield from sorted((ROOT / "docs").glob("*.md"))
    for folder in ("vtol_offboard", "sitl_stub", "bench"):
        yield from sorted((ROOT / folder).rglob("*.py"))


def test_nothing_points_readers_at_the_shared_notes():
    bad = []
    for path in _checked_files():
        rel = path.relative_to(ROOT).as_posix()
        if rel in SHARED_ALLOWED_FILES:
            continue
        for no, line in enumerate(path.read_text().splitlines(), 1):
            if path == README:
                line = line.replace(README_ALLOWED, "")
            if SHARED.search(line):
                bad.append(f"{rel}:{no}: {line.strip()}")
    assert not bad, ("these lines point at notes outside the repository; point at docs/frames.md, "
                     "docs/ardupilot.md or the README instead:\n" + "\n".join(bad))


TEST_REF = re.compile(r"(?:tests/)?(test_\w+\.py)::(test_\w+)")
CODE_REF = re.compile(r"`((?:vtol_offboard|sitl_stub|bench)/[\w/]+\.py):(\d+)` `([^`]+)`")


def _docs():
    return [README, *sorted((ROOT / "docs").glob("*.md"))]


def test_docs_name_only_tests_that_exist():
    missing = []
    for doc in _docs():
        for file, name in TEST_REF.findall(doc.read_text()):
            path = ROOT / "tests" / file
            if not path.exists() or not re.search(rf"^def {name}\(", path.read_text(), re.M):
                missing.append(f"{doc.name}: tests/{file}::{name}")
    assert not missing, "docs name tests that do not exist:\n" + "\n".join(missing)


def test_docs_quote_code_that_is_still_there():
    """docs/ardupilot.md ties each fact to `file:line` `code`; the code must still be in the file
    (the line number may drift, the quoted code may not disappear unnoticed)."""
    refs = [(doc, m) for doc in _docs() for m in CODE_REF.finditer(doc.read_text())]
    assert any(doc.name == "ardupilot.md" for doc, _ in refs), "docs/ardupilot.md quotes no code"
    gone = []
    for doc, m in refs:
        path, _line, code = ROOT / m.group(1), int(m.group(2)), m.group(3)
        if not path.exists() or code not in path.read_text():
            gone.append(f"{doc.name}: {m.group(1)}:{m.group(2)} `{code}`")
    assert not gone, "docs quote code that is no longer in the named file:\n" + "\n".join(gone)
