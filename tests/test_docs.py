"""The README stays a user's page, the history short, and CI runs the README's test command."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
README_LINES, HISTORY_LINES = 250, 300  # issue 32


def test_the_readme_and_the_history_keep_their_length():
    assert len((ROOT / "README.md").read_text().splitlines()) <= README_LINES
    assert len((ROOT / "docs" / "HISTORY.md").read_text().splitlines()) <= HISTORY_LINES


def test_ci_runs_the_readmes_test_command():
    readme = (ROOT / "README.md").read_text()
    command = re.search(r"^pip install torch==\S+ -e '\.\[test\]' && .*$", readme, re.M)
    assert command is not None, "the README's test command is missing"
    assert command.group(0) in (ROOT / ".ci" / "run").read_text().splitlines()
