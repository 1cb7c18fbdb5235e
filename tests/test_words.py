"""The product speaks of the product: what a user reads (README, CHANGELOG, docs/, presets,
docstrings and comments in the package, benchmarks and scripts, test names) describes what the
software does and what was run (command, machine, date), never how it was developed, and
names no file the user does not have.

None of the words is used in a technical sense in these files today (no Ray or HTTP session):
where one is needed, name it (e.g. "a Ray cluster") so the check stays this simple.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

FORBIDDEN = re.compile(
    r"\bsessions?\b|\bthis round\b|\bissues?\b",
    re.IGNORECASE,
)
"""Words of the development history: sittings, rounds of work and the tracker's threads. Every
"issue" in these files meant a tracker thread ("the issue", "issue #9", "issue 12", "the
KartTrack issue"), so the noun is out altogether; "issued" stays."""
OUTSIDE = re.compile(r"\bDESIGN\b|\.\./shared/")
"""Files a user does not have: the design notes the package was built from ("DESIGN.md section
7") and tools beside the checkout."""


def _read_files() -> list[str]:
    """Every user-read text file, relative to the repository root."""
    patterns = [
        "README.md",
        "CHANGELOG.md",
        "docs/**/*.md",
        "docs/**/*.json",
        "docs/conf.py",
        "agents/*.toml",
        "envs/*.toml",
        "smppi_gym/**/*.py",
        "benchmarks/**/*.py",
        "scripts/**/*.py",
    ]
    files = {p for pattern in patterns for p in ROOT.glob(pattern) if p.is_file()}
    return sorted(str(p.relative_to(ROOT)) for p in files)


def _hits(text: str) -> list[str]:
    """``line: text`` of each line holding a forbidden word."""
    return [
        f"{number}: {line.strip()}"
        for number, line in enumerate(text.splitlines(), start=1)
        if FORBIDDEN.search(line) or OUTSIDE.search(line)
    ]


@pytest.mark.parametrize("relative", _read_files())
def test_no_development_words(relative: str) -> None:
    hits = _hits((ROOT / relative).read_text(encoding="utf-8"))
    assert not hits, f"{relative} speaks of how it was developed:\n" + "\n".join(hits)


def test_no_development_words_in_test_names() -> None:
    names = []
    for file in sorted((ROOT / "tests").glob("**/*.py")):
        names.append(file.stem)
        tree = ast.parse(file.read_text(encoding="utf-8"))
        names += [
            node.name
            for node in ast.walk(tree)
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)
        ]
    spaced = [name for name in names if FORBIDDEN.search(name.replace("_", " "))]
    assert not spaced, f"test names that speak of how the software was developed: {spaced}"


@pytest.mark.parametrize(
    "line",
    [
        "rerun in session 7",
        "Sessions 4 and 5",
        "what this round changed",
        "This Round cut the floor",
        "the issue's floor",
        "(issue #9, part 2)",
        "issue 12, item 1",
        "as the issues #3 and #4 say",
        "section 1 of the KartTrack issue",
        "(DESIGN.md section 7)",
        "python ../shared/tools/layering.py",
    ],
)
def test_pattern_catches_development_words(line: str) -> None:
    assert _hits(line)


@pytest.mark.parametrize(
    "line",
    [
        "a tissue of lies",  # word boundaries
        "the round trip of the JSON",
        "each round of the aggregation",
        "the issued warning",
        "the design of the cost",
    ],
)
def test_pattern_spares_product_words(line: str) -> None:
    assert not _hits(line)
