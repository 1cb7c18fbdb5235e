"""``scripts/merge_study_rows.py``: the unknown-friction study's committed tables are what their
CSVs give, and a scenario split into two runs merges back into the files of one."""

import csv
import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
KART = ROOT / "docs" / "results" / "kart_study"
_spec = importlib.util.spec_from_file_location(
    "merge_study_rows", ROOT / "scripts" / "merge_study_rows.py"
)
assert _spec and _spec.loader
merge = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(merge)


@pytest.mark.parametrize("scenario", ["validation", "rain", "low"])
def test_each_committed_table_is_the_one_its_csvs_give(scenario):
    assert merge.main([scenario, "--check"]) == 0


def _write(path: Path, rows: list[dict]) -> None:
    """As the study writes its CSVs: none where there are no rows (no estimated agent)."""
    if not rows:
        return
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def _split(tmp_path: Path, later: str) -> Path:
    """A copy of the committed low files without ``later``'s rows, and a run folder holding
    only those rows (as ``kart-study --methods <later>`` writes it)."""
    results = tmp_path / "docs" / "results" / "kart_study"
    results.mkdir(parents=True)
    (tmp_path / "docs" / "figures").mkdir()
    run = tmp_path / "run"
    run.mkdir()
    for name, run_name in (("episodes", "episodes"), ("corners", "estimate_corners")):
        rows = merge.read_rows(KART / f"low_estimated_{name}.csv")
        _write(results / f"low_estimated_{name}.csv", [r for r in rows if r["method"] != later])
        _write(run / f"{run_name}.csv", [r for r in rows if r["method"] == later])
    first = (KART / "low_estimated.md").read_text().splitlines()[0]
    (results / "low_estimated.md").write_text(first + "\n\nearlier rows only\n")
    (run / "table.md").write_text(first + "\n")
    (run / f"friction_estimate_{later}.png").write_bytes(b"png")
    return run


def test_a_scenario_run_in_two_parts_merges_into_the_files_of_one(tmp_path):
    run = _split(tmp_path, "smppi_assumed")  # a middle row: the merge restores study order
    assert merge.main(["low", str(run)], root=tmp_path) == 0
    results = tmp_path / "docs" / "results" / "kart_study"
    for name in ("low_estimated.md", "low_estimated_episodes.csv", "low_estimated_corners.csv"):
        assert (results / name).read_text() == (KART / name).read_text(), name
    figure = tmp_path / "docs" / "figures" / "kart_low_estimate_smppi_assumed.png"
    assert figure.read_bytes() == b"png"


def test_rows_committed_already_or_another_title_are_refused_and_nothing_changes(tmp_path):
    run = _split(tmp_path, "mppi_assumed")
    results = tmp_path / "docs" / "results" / "kart_study"
    assert merge.main(["low", str(run)], root=tmp_path) == 0
    merged = {p.name: p.read_text() for p in results.iterdir()}
    assert merge.main(["low", str(run)], root=tmp_path) == 2  # mppi_assumed is in already
    (run / "table.md").write_text("### KartTrack low friction, 3 laps requested\n")
    assert merge.main(["low", str(run)], root=tmp_path) == 2
    assert {p.name: p.read_text() for p in results.iterdir()} == merged


def test_a_folder_that_is_not_a_run_a_smoke_run_or_failed_episodes_are_refused(tmp_path):
    run = _split(tmp_path, "mppi_assumed")
    results = tmp_path / "docs" / "results" / "kart_study"
    before = {p.name: p.read_text() for p in results.iterdir()}
    assert merge.main(["low", str(tmp_path / "nowhere")], root=tmp_path) == 2
    table = (run / "table.md").read_text()
    (run / "table.md").write_text(table + "\nFailed episodes (left out): x: boom\n")
    assert merge.main(["low", str(run)], root=tmp_path) == 2
    (run / "table.md").write_text("### Smoke run (--quick, not a result): " + table[4:])
    assert merge.main(["low", str(run)], root=tmp_path) == 2
    assert {p.name: p.read_text() for p in results.iterdir()} == before
    assert merge.main(["rain", "--check"], root=tmp_path) == 2  # no rain files there


def test_the_check_catches_an_edited_table(tmp_path):
    run = _split(tmp_path, "reference_driver")
    assert merge.main(["low", str(run)], root=tmp_path) == 0
    page = tmp_path / "docs" / "results" / "kart_study" / "low_estimated.md"
    page.write_text(page.read_text().replace("| 97.74 |", "| 96.74 |"))
    assert merge.main(["low", "--check"], root=tmp_path) == 1


def test_a_run_folder_and_check_exclude_each_other():
    with pytest.raises(SystemExit):
        merge.main(["low"])
