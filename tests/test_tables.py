"""The result and performance tables of README.md and docs/ are those that
``scripts/make_tables.py`` writes from the committed files in docs/results/."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
_spec = importlib.util.spec_from_file_location("make_tables", ROOT / "scripts" / "make_tables.py")
assert _spec and _spec.loader
make_tables = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_tables)


def test_every_marked_table_matches_its_files():
    assert make_tables.stale() == [], "run: python scripts/make_tables.py"


def test_every_generated_table_is_used_somewhere():
    text = "".join(p.read_text() for p in make_tables.pages())
    unused = [n for n in make_tables.TABLES if f"<!-- table:{n} -->" not in text]
    assert unused == []


def test_an_edited_number_is_caught(tmp_path):
    (tmp_path / "docs").mkdir()
    page = ROOT / "README.md"
    text = page.read_text()
    assert "| SMPPI | 5 / 5 / 5 | 0 / 0 / 0 | 93.5 |" in text
    (tmp_path / "README.md").write_text(text.replace("| 93.5 |", "| 93.4 |", 1))
    assert make_tables.stale(tmp_path) == ["README.md: kart-presets-summary"]


def test_unknown_table_names_the_file_and_the_known_ones():
    with pytest.raises(ValueError, match=r"x\.md: unknown table 'nope'.*kart-tuned"):
        make_tables.render("<!-- table:nope -->\n<!-- /table -->", "x.md")


def test_max_slip_is_the_worst_seed_and_act_time_the_mean_over_seeds():
    tuned = make_tables.kart_tuned()
    smppi = next(line for line in tuned.splitlines() if line.startswith("| SMPPI |"))
    cells = [c.strip() for c in smppi.strip("|").split("|")]
    # seeds 0-2 reached 7.3, 19.0 and 18.2 degrees; their median acts 66.0, 64.0, 64.9 ms
    assert cells[10] == "19.0" and cells[-1] == "65"
