"""Write the result and performance tables of README.md and docs/*.md from docs/results/.

Every table between ``<!-- table:NAME -->`` and ``<!-- /table -->`` in README.md and in the
markdown pages under docs/ is generated here, from the committed episode CSVs and benchmark
JSON in ``docs/results/``, so the numbers in the text match their files by construction::

    python scripts/make_tables.py          # rewrite every marked table in place
    python scripts/make_tables.py --check  # exit 1 naming each table that differs

``tests/test_tables.py`` runs the check. Aggregates over seeds: laps and resets are listed per
seed; lap and corner times, mean |delta a| and act times are means over the seeds (corner and
lap times over the seeds that completed one); max slip is the worst seed's.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import statistics
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
KART = RESULTS / "kart_study"
MARKER = re.compile(r"(<!-- table:([a-z0-9-]+) -->\n)(.*?)(<!-- /table -->)", re.S)
LABELS = (("SGF(eps)", "SGF(ε)"), ("Omega", "Ω"), ("a_{-1}", "a₋₁"))

Row = dict[str, str]


def read_csv(path: Path) -> list[Row]:
    """The rows of a committed CSV."""
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def label(row: Row) -> str:
    """The row's method label with the Greek letters the docs use."""
    text = row["label"]
    for plain, greek in LABELS:
        text = text.replace(plain, greek)
    return text


def floats(rows: Iterable[Row], key: str) -> list[float]:
    """The finite values of column ``key``."""
    values = [float(r[key]) for r in rows]
    return [v for v in values if math.isfinite(v)]


def mean(rows: Sequence[Row], key: str, digits: int) -> str:
    """Mean over the rows' finite values of ``key``; ``N/A`` when there are none."""
    values = floats(rows, key)
    return f"{statistics.fmean(values):.{digits}f}" if values else "N/A"


def mean_std(values: Sequence[float], digits: int = 0) -> str:
    """``mean ± std`` (population std), ``-`` for no values."""
    if not values:
        return "-"
    return f"{statistics.fmean(values):.{digits}f} ± {statistics.pstdev(values):.{digits}f}"


def table(head: Sequence[str], body: Iterable[Sequence[str]]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(cells) + " |" for cells in body]
    return "\n".join(lines) + "\n"


def groups(rows: Iterable[Row]) -> dict[tuple[str, str], list[Row]]:
    """Rows by (model, method) in first-seen order."""
    out: dict[tuple[str, str], list[Row]] = {}
    for r in rows:
        out.setdefault((r["model"], r["method"]), []).append(r)
    return out


# --- the pendulum study -------------------------------------------------------------------


def pendulum_groups() -> dict[str, list[Row]]:
    rows = read_csv(RESULTS / "pendulum_v2" / "episodes.csv")
    return {m: rs for (_, m), rs in groups(rows).items()}


def pendulum_totals(rows: Sequence[Row]) -> list[str]:
    ok = [float(r["steps_to_success"]) for r in rows if r["success"] == "True"]
    return [
        f"{len(ok)}/{len(rows)}",
        mean_std(ok),
        mean_std(floats(rows, "total_cost")),
        mean(rows, "mean_abs_diff", 4),
        mean(rows, "smoothness_sm", 5),
    ]


PENDULUM_TOTALS = ("successes", "steps to success", "total cost", "mean abs Δa", "Sm")


def pendulum_summary() -> str:
    """The pendulum study, one row per method (docs/results/pendulum_v2/episodes.csv)."""
    body = [[label(rs[0]), *pendulum_totals(rs)] for rs in pendulum_groups().values()]
    return table(("method", *PENDULUM_TOTALS), body)


def pendulum_full() -> str:
    """The pendulum study per initial velocity: successes/seeds (mean steps to success)."""
    body = []
    velocities: list[float] = []
    for rs in pendulum_groups().values():
        velocities = sorted({float(r["theta_dot0"]) for r in rs})
        cells = []
        for v in velocities:
            vr = [r for r in rs if float(r["theta_dot0"]) == v]
            ok = [float(r["steps_to_success"]) for r in vr if r["success"] == "True"]
            cells.append(f"{len(ok)}/{len(vr)}" + (f" ({statistics.fmean(ok):.0f})" if ok else ""))
        body.append([label(rs[0]), *cells, *pendulum_totals(rs)])
    head = ("method", *(f"{v:+.0f}".replace("+0", "0") for v in velocities), *PENDULUM_TOTALS)
    return table(head, body)


# --- the kart study ---------------------------------------------------------------------------


def per_seed(rows: Sequence[Row], key: str) -> str:
    return " / ".join(f"{float(r[key]):.0f}" for r in rows)


def act_ms(rows: Sequence[Row]) -> str:
    values = floats(rows, "act_ms_median")
    value = statistics.fmean(values)
    if value < 0.05:
        return "< 0.1"
    return f"{value:.0f}" if value >= 10 else f"{value:.1f}"


def kart_cells(rows: Sequence[Row], corners: bool) -> list[str]:
    slip = max(floats(rows, "max_slip_deg"))
    cells = [per_seed(rows, "laps"), per_seed(rows, "resets"), mean(rows, "lap_time_mean_s", 1)]
    if corners:
        cells += [mean(rows, f"C{c}_s", 2) for c in range(1, 7)]
    smoothness = f"{mean(rows, 'da_steer_rad', 3)} / {mean(rows, 'da_speed_mps', 3)}"
    return [*cells, f"{slip:.1f}", smoothness]


KART_HEAD = ("laps (per seed)", "resets (per seed)", "lap time s")
CORNER_HEAD = tuple(f"C{c} s" for c in range(1, 7))
KART_TAIL = ("max slip ° (worst seed)", "mean abs Δa steering rad / speed m/s")


def kart_rows(*files: str, methods: Sequence[str] | None = None) -> list[list[Row]]:
    """The (model, method) groups of the named episode CSVs, in the order of ``methods``
    (default: as they come)."""
    found: dict[str, list[Row]] = {}
    for name in files:
        for (_, method), rs in groups(read_csv(KART / f"{name}_episodes.csv")).items():
            found.setdefault(method, rs)
    return [found[m] for m in (methods or list(found))]


Extra = tuple[Sequence[str], Callable[[Sequence[Row]], list[str]]]
"""Columns before the scores: their headers and the cells of one (model, method) group."""


def kart_table(
    groups_: Sequence[list[Row]], corners: bool, act: bool, extra: Extra | None = None
) -> str:
    """One row per group: laps, resets, lap time, (corner times), max slip, mean |delta a|,
    (act ms)."""
    head = ["method", *(extra[0] if extra else ()), *KART_HEAD]
    head += [*(CORNER_HEAD if corners else ()), *KART_TAIL, *(("act ms",) if act else ())]
    body = []
    for rs in groups_:
        cells = [label(rs[0]), *(extra[1](rs) if extra else ()), *kart_cells(rs, corners)]
        body.append(cells + ([act_ms(rs)] if act else []))
    return table(head, body)


PRESET_FILES = ("validation_mu_margin1", "validation_mu_margin1_other_methods")
KART_ORDER = (
    "smppi",
    "smppi_no_omega",
    "mppi",
    "mppi_sgf_noise",
    "mppi_sgf_control",
    "mppi_action_cost",
    "sac",
    "reference_driver",
)


def kart_presets_summary() -> str:
    """The kart study at the presets' settings, condensed."""
    return kart_table(kart_rows(*PRESET_FILES, methods=KART_ORDER), corners=False, act=False)


def kart_presets() -> str:
    """The kart study at the presets' settings, with corner times and act times."""
    return kart_table(kart_rows(*PRESET_FILES, methods=KART_ORDER), corners=True, act=True)


def kart_tuned() -> str:
    """The kart study at the lap-time rule's points."""
    rows = kart_rows("validation_mu_margin1_tuned", methods=KART_ORDER)
    return kart_table(rows, corners=True, act=True)


def _smooth_point(rows: Sequence[Row]) -> list[str]:
    chosen = json.loads((KART / "tuning_mu_margin1_smooth.json").read_text())["chosen"]
    point = chosen.get(f"learned/{rows[0]['method']}", {}).get("point")
    if point is None:
        return ["-"]
    return [f"× {point['noise_scale']:g}, × {point['temperature_scale']:g}"]


def kart_smooth() -> str:
    """The kart study at the smooth rule's points; SGF(ε) and SGF(U) chose the presets' point,
    so their rows are the preset-settings run's."""
    rows = kart_rows("validation_mu_margin1_smooth", *PRESET_FILES, methods=KART_ORDER)
    extra: Extra = (("grid point (noise std ×, λ ×)",), _smooth_point)
    return kart_table(rows, corners=True, act=False, extra=extra)


def kart_oracle() -> str:
    """The oracle control rows (the plant's twin as the model)."""
    files = ("validation_oracle_margin1", "validation_oracle_margin1_other_methods")
    return kart_table(kart_rows(*files, methods=KART_ORDER[:6]), corners=False, act=False)


def kart_appendix() -> str:
    """The appendix friction at 60 km/h: SMPPI and MPPI under each setting."""
    runs = (
        ("presets", "appendix_mu_margin1"),
        ("lap-time rule", "appendix_mu_margin1_tuned"),
        ("smooth rule", "appendix_mu_margin1_smooth"),
    )
    body = []
    for settings, name in runs:
        for rs in kart_rows(name, methods=("smppi", "mppi")):
            body.append([settings, label(rs[0]), *kart_cells(rs, corners=False)])
    return table(("settings", "method", *KART_HEAD, *KART_TAIL), body)


# --- the kart MPC over K ---------------------------------------------------------------------

SWEEP_METHODS = (("mppi", "MPPI"), ("smppi", "SMPPI"))


def sweep_cells(name: str = "kart_k_sweep") -> dict[tuple[str, int, int], list[Row]]:
    """A K sweep's episodes (docs/results/<name>.csv) by (method, K, T), in file order."""
    out: dict[tuple[str, int, int], list[Row]] = {}
    for r in read_csv(RESULTS / f"{name}.csv"):
        out.setdefault((r["method"], int(r["num_samples"]), int(r["horizon"])), []).append(r)
    return out


def clean(rows: Sequence[Row]) -> bool:
    """Every seed finished its laps with no reset."""
    return all(r["resets"] == "0" and r["laps"] == r["laps_asked"] for r in rows)


def pooled_laps(rows: Sequence[Row]) -> list[float]:
    """Every completed lap's time (s), all seeds pooled."""
    return [t for r in rows for t in json.loads(r["lap_times_s"])]


def kart_k_sweep(name: str = "kart_k_sweep") -> str:
    """Per method and (K, T): laps and resets per seed, the pooled lap time, mean |delta a|,
    act p50 (median over the seeds) and p99 (the worst seed's)."""
    body = []
    for (method, k, horizon), rs in sweep_cells(name).items():
        laps = pooled_laps(rs)
        body.append(
            [
                dict(SWEEP_METHODS)[method],
                str(k),
                str(horizon),
                per_seed(rs, "laps"),
                per_seed(rs, "resets"),
                f"{statistics.fmean(laps):.1f}" if laps else "N/A",
                f"{mean(rs, 'da_steer_rad', 3)} / {mean(rs, 'da_speed_mps', 3)}",
                f"{statistics.median(floats(rs, 'act_p50_ms')):.1f}",
                f"{max(floats(rs, 'act_p99_ms')):.1f}",
            ]
        )
    head = ("method", "K", "T", *KART_HEAD[:2], "lap time s (all laps)")
    return table((*head, KART_TAIL[1], "act p50 ms", "act p99 ms (worst seed)"), body)


def kart_k_sweep_sentence() -> str:
    """The README's sentence: the smallest K (T = 40) at which each method laps cleanly on
    every seed, and its act time."""
    cells = sweep_cells()
    parts = []
    for method, name in SWEEP_METHODS:
        ks = sorted(k for (m, k, t), rs in cells.items() if m == method and t == 40 and clean(rs))
        if not ks:
            parts.append(f"{name} at no K tried")
            continue
        rs = cells[(method, ks[0], 40)]
        act = statistics.median(floats(rs, "act_p50_ms"))
        parts.append(f"{name} from K = {ks[0]} ({act:.1f} ms per act, p50)")
    seeds = len({r["seed"] for rs in cells.values() for r in rs})
    return (
        f"Over K, on the validation friction (friction-aware model, 1 m margin, 2 laps, "
        f"{seeds} seeds, T = 40), every seed laps with no reset for {' and '.join(parts)}; "
        "[docs/results/kart_k_sweep.md](docs/results/kart_k_sweep.md) has the curve.\n"
    )


# --- the comparison runner ------------------------------------------------------------------


def compare_pendulum() -> str:
    """The table ``smppi-gym compare`` printed (docs/results/compare_pendulum/table.md)."""
    return (RESULTS / "compare_pendulum" / "table.md").read_text()


# --- performance ------------------------------------------------------------------------------


def bench_mppi() -> str:
    """Sampling core against pytorch_mppi (docs/results/bench_mppi.json), medians in ms."""
    body = []
    for r in json.loads((RESULTS / "bench_mppi.json").read_text())["results"]:
        ms = r["median_ms"]
        body.append(
            [r["controller"], str(r["K"]), str(r["T"])]
            + [f"{ms[k]:.2f}" for k in ("ours", "ours+c", "theirs", "theirs+c")]
            + [f"{ms['theirs'] / ms['ours+c']:.2f}"]
        )
    head = ("controller", "K", "T", "ours ms", "ours+c ms", "pytorch_mppi ms")
    return table((*head, "pytorch_mppi compiled ms", "theirs / ours+c"), body)


KART_MODELS = (
    ("paper", "paper protocol, h = 2"),
    ("mu", "friction-aware, h = 2"),
    ("default", "default (grip-limit data), h = 4"),
)


def bench_kart_mpc() -> str:
    """Kart MPC acts at K = 10000 against the sgemm floor (bench_kart_mpc*.json)."""
    body = []
    for name in ("bench_kart_mpc_2threads.json", "bench_kart_mpc.json"):
        doc = json.loads((RESULTS / name).read_text())
        rows = {(r["method"], r["model"]): r for r in doc["rows"] if r["num_samples"] == 10000}
        for model, text in KART_MODELS:
            mppi, smppi = rows[("mppi", model)], rows[("smppi", model)]
            body.append(
                [text, str(doc["meta"]["threads"])]
                + [f"{mppi['act_ms']:.1f}", f"{smppi['act_ms']:.1f}"]
                + [f"{mppi['floor_ms']:.1f} ({mppi['paper_net_floor_ms']:.1f})"]
                + [f"{r['ratio']:.2f} ({r['ratio_paper_net']:.2f})" for r in (mppi, smppi)]
            )
    head = ("model", "threads", "MPPI ms", "SMPPI ms", "floor ms")
    return table((*head, "MPPI / floor", "SMPPI / floor"), body)


def _spread(values: Sequence[float], digits: int) -> str:
    """``min / median / max``."""
    low, mid, high = min(values), statistics.median(values), max(values)
    return f"{low:.{digits}f} / {mid:.{digits}f} / {high:.{digits}f}"


BENCH_RUNS = RESULTS / "bench_kart_mpc_runs"
BENCH_RUNS_MACHINE_C = RESULTS / "bench_kart_mpc_runs_machine_c"
"""The same five runs on machine C (docs/performance.md), with the same code."""
BENCH_RUNS_CURRENT = RESULTS / "bench_kart_mpc_runs_machine_c_onednn"
"""The five runs of the current code (oneDNN layers, noise drawn ahead) on machine C."""


def bench_kart_mpc_runs(folder: Path = BENCH_RUNS) -> str:
    """The friction-aware model's act at K = 10000 against its floor over repeated runs
    (``folder``/{2threads,1thread}_run*.json): min / median / max."""
    body = []
    for threads, pattern in ((2, "2threads_run*.json"), (1, "1thread_run*.json")):
        docs = [json.loads(p.read_text()) for p in sorted(folder.glob(pattern))]
        rates = [d["meta"]["sgemm_gflops"] for d in docs]
        for method in ("mppi", "smppi"):
            rows = [r for d in docs for r in d["rows"] if r["method"] == method]
            body.append(
                [
                    method.upper(),
                    str(threads),
                    str(len(docs)),
                    ", ".join(f"{r:.0f}" for r in rates),
                    _spread([r["act_ms"] for r in rows], 1),
                    _spread([r["ratio_paper_net"] for r in rows], 2),
                    _spread([r["ratio"] for r in rows], 2),
                ]
            )
    head = ("method", "threads", "runs", "sgemm GFLOP/s per run", "act ms")
    head = (*head, "act / floor (paper net)")
    return table((*head, "act / floor (folded net)"), body)


def bench_kart_mpc_tail(folder: Path = BENCH_RUNS) -> str:
    """Closed-loop act times along the validation lap over repeated runs
    (``folder``/tail_run*.json): min / median / max over the runs."""
    docs = [json.loads(p.read_text()) for p in sorted(folder.glob("tail_run*.json"))]
    body = []
    for method in ("mppi", "smppi"):
        rows = [r for d in docs for r in d["rows"] if r["method"] == method]
        cells = [_spread([r[f"{q}_ms"] for r in rows], 1) for q in ("p50", "p95", "p99", "max")]
        over = max(r["over_period"] for r in rows)
        body.append(
            [method.upper(), str(len(rows)), str(rows[0]["acts"]), *cells, f"{100 * over:.1f} %"]
        )
    head = ("method", "runs", "acts per run", "p50 ms", "p95 ms", "p99 ms", "max ms")
    return table((*head, "over 100 ms (worst run)"), body)


def _bench_kart_mpc_clause(folder: Path) -> str:
    """What the 2-thread and tail runs of ``folder`` say: median act ms per method, the range
    of act / floor, the worst p99, each against its target."""
    tails = [json.loads(p.read_text()) for p in sorted(folder.glob("tail_run*.json"))]

    def rows(docs: list[dict], method: str) -> list[dict]:
        return [r for d in docs for r in d["rows"] if r["method"] == method]

    methods = ("mppi", "smppi")

    def runs_of(threads: str) -> list[dict]:
        return [json.loads(p.read_text()) for p in sorted(folder.glob(f"{threads}_run*.json"))]

    def against_floor(runs: list[dict], target: float) -> tuple[str, str]:
        ratios = [r["ratio_paper_net"] for m in methods for r in rows(runs, m)]
        met = {m: sum(r["ratio_paper_net"] <= target for r in rows(runs, m)) for m in methods}
        if not any(met.values()):
            verdict = "missed in every run"
        elif min(met.values()) == len(runs):
            verdict = "met in every run"
        else:
            verdict = f"met in {met['mppi']} (MPPI) and {met['smppi']} (SMPPI) of {len(runs)} runs"
        return f"{min(ratios):.2f}–{max(ratios):.2f}×", f"target {target}×: {verdict}"

    runs = runs_of("2threads")
    acts = {m: statistics.median(r["act_ms"] for r in rows(runs, m)) for m in methods}
    p99 = {m: max(r["p99_ms"] for r in rows(tails, m)) for m in methods}
    tail_met = "met" if max(p99.values()) < 100 else "missed"
    (two, two_target), (one, one_target) = (
        against_floor(runs, 1.5),
        against_floor(runs_of("1thread"), 1.4),
    )
    return (
        f"{acts['mppi']:.0f} ms (MPPI) and {acts['smppi']:.0f} ms (SMPPI); over {len(runs)} runs "
        f"that is {two} the floor of its network's arithmetic ({two_target}), {one} on 1 "
        f"thread ({one_target}), and the worst p99 of {len(tails)} runs of 200 closed-loop acts "
        f"is {p99['mppi']:.0f} / {p99['smppi']:.0f} ms (target under the 100 ms period: "
        f"{tail_met})"
    )


def bench_kart_mpc_sentence() -> str:
    """The README's sentence on the kart act against its floor and its tail: the current code's
    five runs on machine C (results/bench_kart_mpc_runs_machine_c_onednn/)."""
    return (
        "At the paper's size (K = 10000, T = 40, the friction-aware model, 2 cores of a Zen 5 "
        f"AMD EPYC) a kart act takes {_bench_kart_mpc_clause(BENCH_RUNS_CURRENT)} "
        "([performance](docs/performance.md)).\n"
    )


def bench_kart_oracle() -> str:
    """The oracle's act, eager / compiled (bench_kart_oracle_*.json), median ms."""
    body = []
    for name in ("bench_kart_oracle_1thread.json", "bench_kart_oracle_2threads.json"):
        doc = json.loads((RESULTS / name).read_text())
        rows = {(r["method"], r["model"], r["num_samples"]): r["act_ms"] for r in doc["rows"]}
        cells = [str(doc["meta"]["threads"])]
        for k in (2000, 10000):
            for method in ("mppi", "smppi"):
                eager, compiled = rows[(method, "oracle", k)], rows[(method, "oracle-compiled", k)]
                cells.append(f"{eager:.0f} / {compiled:.0f} ({eager / compiled:.1f}×)")
        body.append(cells)
    head = ("threads", "MPPI, K = 2000", "SMPPI, K = 2000", "MPPI, K = 10000", "SMPPI, K = 10000")
    return table(head, body)


def kart_estimated(scenario: str) -> str:
    """The unknown-friction summary of ``kart_study/<scenario>_estimated_episodes.csv`` and its
    corner passes (``..._corners.csv``), as ``kart-study --estimation`` writes it."""
    from smppi_gym.studies.kart import scored_from_lap
    from smppi_gym.studies.kart_estimation import estimation_summary, read_passes

    rows = read_csv(KART / f"{scenario}_estimated_episodes.csv")
    passes = read_passes(KART / f"{scenario}_estimated_corners.csv")
    for row in rows:
        row["label"] = label(row)
    return estimation_summary(rows, passes, from_lap=scored_from_lap(scenario))


TABLES: dict[str, Callable[[], str]] = {
    "pendulum-summary": pendulum_summary,
    "pendulum-full": pendulum_full,
    "kart-presets-summary": kart_presets_summary,
    "kart-presets": kart_presets,
    "kart-tuned": kart_tuned,
    "kart-smooth": kart_smooth,
    "kart-oracle": kart_oracle,
    "kart-appendix": kart_appendix,
    "kart-k-sweep": kart_k_sweep,
    "kart-k-sweep-estimated": lambda: kart_k_sweep("kart_k_sweep_estimated"),
    "kart-k-sweep-machine-a": lambda: kart_k_sweep("kart_k_sweep_machine_a"),
    "compare-pendulum": compare_pendulum,
    "bench-mppi": bench_mppi,
    "bench-kart-mpc": bench_kart_mpc,
    "bench-kart-mpc-runs": bench_kart_mpc_runs,
    "bench-kart-mpc-tail": bench_kart_mpc_tail,
    "bench-kart-mpc-runs-machine-c": lambda: bench_kart_mpc_runs(BENCH_RUNS_MACHINE_C),
    "bench-kart-mpc-tail-machine-c": lambda: bench_kart_mpc_tail(BENCH_RUNS_MACHINE_C),
    "bench-kart-mpc-runs-current": lambda: bench_kart_mpc_runs(BENCH_RUNS_CURRENT),
    "bench-kart-mpc-tail-current": lambda: bench_kart_mpc_tail(BENCH_RUNS_CURRENT),
    "kart-performance": lambda: bench_kart_mpc_sentence() + kart_k_sweep_sentence(),
    "bench-kart-oracle": bench_kart_oracle,
    "kart-rain-estimated": lambda: kart_estimated("rain"),
    "kart-low-estimated": lambda: kart_estimated("low"),
    "kart-validation-estimated": lambda: kart_estimated("validation"),
}


def pages(root: Path = ROOT) -> list[Path]:
    """The markdown files whose tables are generated: README.md and docs/**/*.md."""
    return [root / "README.md", *sorted((root / "docs").rglob("*.md"))]


def render(text: str, source: str) -> str:
    """``text`` with every marked table regenerated; ``ValueError`` for an unknown name."""

    def fill(match: re.Match[str]) -> str:
        name = match.group(2)
        if name not in TABLES:
            raise ValueError(f"{source}: unknown table {name!r}; known: {sorted(TABLES)}")
        return match.group(1) + TABLES[name]() + match.group(4)

    return MARKER.sub(fill, text)


def stale(root: Path = ROOT) -> list[str]:
    """``file: table`` for every marked table whose text differs from its generated one."""
    out = []
    for path in pages(root):
        text = path.read_text()
        for match in MARKER.finditer(text):
            if render(match.group(0), str(path)) != match.group(0):
                out.append(f"{path.relative_to(root)}: {match.group(2)}")
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only report stale tables")
    args = parser.parse_args(argv)
    if args.check:
        bad = stale()
        for line in bad:
            print(f"stale table: {line} (run python scripts/make_tables.py)", file=sys.stderr)
        return 1 if bad else 0
    for path in pages():
        text = path.read_text()
        new = render(text, str(path))
        if new != text:
            path.write_text(new)
            print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
