"""Add a later run's rows to an unknown-friction study's committed files.

A scenario's rows may run at different times on the same code (``kart-study --scenario S
--methods ROW --models learned --track-margin 1`` gives a row the settings ``--estimation``
gives it). This script merges the run's ``episodes.csv`` and ``estimate_corners.csv`` into
``docs/results/kart_study/<S>_estimated_episodes.csv`` and ``..._corners.csv`` in the study's
row order, rebuilds ``<S>_estimated.md`` from the merged CSVs with the functions the study
writes it with, and copies the run's ``friction_estimate_<method>.png`` to
``docs/figures/kart_<S>_estimate_<method>.png``::

    python scripts/merge_study_rows.py rain runs/kart_rain_assumed/rain
    python scripts/merge_study_rows.py rain --check   # exit 1 if the .md differs from its CSVs

Where no committed files exist yet, the run's rows become them. A method already committed, a
run whose columns or title (scenario, steps, seeds, margin) differ, a smoke run, a run with
failed episodes or a folder that is not a run is refused (exit 2), and nothing is written.
"""

from __future__ import annotations

import argparse
import csv
import shutil
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from smppi_gym.runner.outputs import write_csv, write_text
from smppi_gym.studies.kart import scored_from_lap
from smppi_gym.studies.kart_estimation import estimation_methods, estimation_section, read_passes
from smppi_gym.studies.kart_report import markdown_table

ROOT = Path(__file__).resolve().parent.parent
FAILED = "\nFailed episodes (left out):"
"""How run_study's table.md names episodes that failed (the CSVs hold only the others)."""
SMOKE = "### Smoke run"
Row = dict[str, Any]


def read_rows(path: Path) -> list[Row]:
    """The rows of a CSV; none when the file does not exist."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def merged(committed: list[Row], new: list[Row], order: Sequence[str], what: str) -> list[Row]:
    """``committed`` and ``new`` in the study's method order (seeds keep their order)."""
    clash = sorted({r["method"] for r in new} & {r["method"] for r in committed})
    if clash:
        raise ValueError(f"{what}: methods {clash} are committed already; nothing merged")
    if committed and new and list(committed[0]) != list(new[0]):
        raise ValueError(f"{what}: the run's columns {list(new[0])} differ from the committed ones")
    unknown = sorted({r["method"] for r in new} - set(order))
    if unknown:
        raise ValueError(f"{what}: {unknown} are not rows of this study (expected {list(order)})")
    return sorted(committed + new, key=lambda r: order.index(r["method"]))


def study_markdown(title: str, scenario: str, rows: list[Row], corners: Path) -> str:
    """The study's table.md (:func:`smppi_gym.studies.kart.run_study`) from CSV rows and the
    corner passes' CSV."""
    passes = read_passes(corners) if corners.exists() else []
    return markdown_table(rows, title) + (
        "\n" + estimation_section(rows, passes, scored_from_lap(scenario)) if passes else ""
    )


def title_of(markdown: str) -> str:
    return markdown.splitlines()[0].removeprefix("### ")


def main(argv: Sequence[str] | None = None, root: Path = ROOT) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", choices=("validation", "rain", "low"))
    parser.add_argument("run", nargs="?", type=Path, help="the run's OUT/<scenario> folder")
    parser.add_argument("--check", action="store_true", help="only compare the .md with its CSVs")
    args = parser.parse_args(argv)
    if args.check == (args.run is not None):
        parser.error("give a run folder or --check")
    stem = root / "docs" / "results" / "kart_study" / f"{args.scenario}_estimated"
    page, episodes, corners = (
        Path(f"{stem}{end}") for end in (".md", "_episodes.csv", "_corners.csv")
    )
    if args.check:
        if not (page.exists() and episodes.exists()):
            print(f"{page} or {episodes} does not exist: nothing to check", file=sys.stderr)
            return 2
        text = page.read_text()
        if study_markdown(title_of(text), args.scenario, read_rows(episodes), corners) != text:
            print(f"{page} differs from its CSVs", file=sys.stderr)
            return 1
        return 0
    missing = [
        str(args.run / n) for n in ("table.md", "episodes.csv") if not (args.run / n).exists()
    ]
    if missing:
        print(f"not a kart-study run folder: {', '.join(missing)} missing", file=sys.stderr)
        return 2
    run_table = (args.run / "table.md").read_text()
    if FAILED in run_table or run_table.startswith(SMOKE):
        print(
            f"{args.run}: a smoke run or one with failed episodes; rerun it (the failed "
            "episodes, or without --quick) before merging",
            file=sys.stderr,
        )
        return 2
    title = title_of(run_table)
    if page.exists() and title_of(page.read_text()) != title:
        print(f"the run's title {title!r} differs from {page}'s", file=sys.stderr)
        return 2
    order = estimation_methods(args.scenario)
    try:
        rows = merged(read_rows(episodes), read_rows(args.run / "episodes.csv"), order, "episodes")
        passes = merged(
            read_rows(corners), read_rows(args.run / "estimate_corners.csv"), order, "corners"
        )
    except ValueError as error:
        print(error, file=sys.stderr)
        return 2
    write_csv(episodes, rows)
    if passes:
        write_csv(corners, passes)
    write_text(page, study_markdown(title, args.scenario, rows, corners))
    for figure in sorted(args.run.glob("friction_estimate_*.png")):
        method = figure.stem.removeprefix("friction_estimate_")
        shutil.copyfile(
            figure, root / "docs" / "figures" / f"kart_{args.scenario}_estimate_{method}.png"
        )
    print(f"{page}: {len(rows)} episodes, {len(passes)} corner passes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
