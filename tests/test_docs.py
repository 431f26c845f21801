"""The front door's promises (issue 40): the README is short with the quick start first, every file in
docs/results/ is in its index and every index entry names a file that is there, and every path a doc
cites under docs/results/ exists."""

import re
from pathlib import Path

ROOT = Path(__file__).parents[1]
RESULTS = ROOT / "docs" / "results"


def test_the_readme_is_a_front_page():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 170, len(lines)
    long = [i + 1 for i, line in enumerate(lines) if len(line) > 200]
    assert not long, f"README lines over 200 characters: {long}"
    start = next(i for i, line in enumerate(lines) if line.startswith("## Quick start"))
    assert start < 30 and "wpcanode demo" in "\n".join(lines[start : start + 15])


def _indexed() -> set[str]:
    """Every name the index's tables give in backticks (a folder as ``name/``), completed where an entry
    abbreviates a sibling by its suffix (``experiment_x.md``, ``.json``)."""
    names = set()
    for row in (RESULTS / "index.md").read_text().splitlines():
        if not row.startswith("| `"):
            continue
        cell = row.split(" | ")[0]
        last = None
        for token in re.findall(r"`([^`]+)`", cell):
            if token.startswith(".") and last is not None:
                token = last.rsplit(".", 1)[0] + token
            names.add(token.rstrip("/"))
            last = token
    return names


def test_every_result_file_is_indexed_and_every_entry_exists():
    present = {p.name for p in RESULTS.iterdir() if p.name != "index.md"}
    indexed = _indexed()
    assert not present - indexed, f"in docs/results/ but not in index.md: {sorted(present - indexed)}"
    assert not indexed - present, f"in index.md but not in docs/results/: {sorted(indexed - present)}"


def test_every_cited_result_path_exists():
    missing = []
    for doc in [ROOT / "README.md", ROOT / "CHANGELOG.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for path, pattern in re.findall(r"docs/results/([A-Za-z0-9_./-]*[A-Za-z0-9_])([*{]?)", doc.read_text()):
            if pattern:  # a glob or brace pattern: at least one file must match its stem
                if not list(RESULTS.glob(path + "*")):
                    missing.append(f"{doc.name}: docs/results/{path}{pattern}...")
                continue
            if not (RESULTS / path).exists():
                missing.append(f"{doc.name}: docs/results/{path}")
    assert not missing, missing
