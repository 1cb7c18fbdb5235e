"""Train and evaluate the learned vehicle model; write the error tables, the figure and weights.

Split: each training segment's first 70 % of windows train the model, the last 30 % test it
(chronological, so no test window overlaps a training window of the same run). Early stopping
holds out part of the training windows (:class:`~smppi_gym.models.vehicle_mlp.TrainingConfig`).
Errors are reported for v_x (m/s), v_y (m/s) and r (rad/s):

- one step: the predicted state after 0.1 s from true history, RMS and maximum absolute error;
- 40 steps open loop: from true history, the model rolls forward on its own predictions under
  the recorded actions; RMS over all 40 predicted steps and the error at step 40.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from smppi_gym.models.vehicle_data import Segment
from smppi_gym.models.vehicle_mlp import (
    ModelMetadata,
    TrainingConfig,
    VehicleMLP,
    load_model,
    make_windows,
    save_model,
    train_mlp,
)

STATE_NAMES = ("v_x", "v_y", "r")
ROLLOUT_STEPS = 40
GRAVITY = 9.81
TRAIN_FRACTION = 0.7
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "vehicle_mlp.pt"
VARIANT_WEIGHTS = {"default": DEFAULT_WEIGHTS, "paper": WEIGHTS_DIR / "vehicle_mlp_paper.pt"}
"""The shipped model variants: ``default`` (what :func:`load_default_vehicle_model` loads, the
closed-loop aggregated model) and ``paper`` (the paper's protocol: manoeuvre data only)."""
TRAJECTORY_STEPS = 10

# The paper's table (CarMaker data): RMS / max error, test and validation.
PAPER_ERRORS = {
    "test": {"v_x": (0.0311, 0.5530), "v_y": (0.0216, 0.4723), "r": (0.0175, 0.2506)},
    "validation": {"v_x": (0.0252, 0.3744), "v_y": (0.0136, 0.1500), "r": (0.0123, 0.1400)},
}


def split_windows(
    segments: Sequence[Segment], history: int, train_fraction: float = TRAIN_FRACTION
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """(train inputs, targets), (test inputs, targets): chronological per segment; a segment
    whose ``meta["train_all"]`` is true (closed-loop data aggregation) trains on all windows."""
    train_x, train_y, test_x, test_y = [], [], [], []
    for seg in segments:
        x, y = make_windows(seg.states, seg.actions, history)
        # Closed-loop (aggregated) runs train whole: their tails hold the exits at the limit.
        cut = len(x) if seg.meta.get("train_all", False) else int(train_fraction * len(x))
        train_x.append(x[:cut])
        train_y.append(y[:cut])
        test_x.append(x[cut:])
        test_y.append(y[cut:])
    return (np.concatenate(train_x), np.concatenate(train_y)), (
        np.concatenate(test_x),
        np.concatenate(test_y),
    )


def held_out_segments(
    segments: Sequence[Segment], train_fraction: float = TRAIN_FRACTION
) -> list[Segment]:
    """The held-out tail of every segment (none of a ``train_all`` one), for evaluation."""
    out = []
    for seg in segments:
        if seg.meta.get("train_all", False):
            continue
        cut = int(train_fraction * len(seg.actions))
        out.append(Segment(seg.states[cut:], seg.actions[cut:], seg.poses[cut:], seg.meta))
    return out


def _predict(net: VehicleMLP, inputs: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        return net(torch.as_tensor(inputs, dtype=torch.float32)).numpy().astype(np.float64)


def grip_usage(segment: Segment, gravity: float = GRAVITY) -> np.ndarray:
    """``(N + 1,)`` lateral acceleration over the grip limit, ``|v_x r| / (mu g)``, at each state
    (steady-state ``a_y = v_x r``), with the road friction from ``meta["mu_trace"]`` or, for a
    uniform road, ``meta["mu"]``; ``ValueError`` when the segment has neither."""
    mu: Any = segment.meta.get("mu_trace", segment.meta.get("mu"))
    if isinstance(mu, str) or mu is None:
        raise ValueError(
            f"segment {segment.meta.get('manoeuvre')!r} has no numeric friction "
            f"(meta 'mu_trace' or 'mu'), got {mu!r}"
        )
    mu = np.broadcast_to(np.asarray(mu, np.float64), (len(segment.states),))
    return np.abs(segment.states[:, 0] * segment.states[:, 2]) / (mu * gravity)


def _window_mask(segment: Segment, history: int, min_grip: float | None) -> np.ndarray:
    """Which states ``t = h - 1 .. N - 1`` may start a window: all, or those with grip usage
    of at least ``min_grip``."""
    n = len(segment.actions) - history + 1
    if min_grip is None:
        return np.ones(max(n, 0), bool)
    return grip_usage(segment)[history - 1 : len(segment.actions)] >= min_grip


def one_step_errors(
    net: VehicleMLP | None,
    segments: Sequence[Segment],
    history: int,
    *,
    min_grip: float | None = None,
) -> dict[str, Any]:
    """RMS and max error of the next state; ``net=None`` is the constant-velocity baseline;
    ``min_grip``: only windows whose last state uses at least that share of the grip
    (:func:`grip_usage`), ``ValueError`` when none does."""
    inputs, targets = [], []
    for s in segments:
        x, y = make_windows(s.states, s.actions, history)
        mask = _window_mask(s, history, min_grip)
        inputs.append(x[mask])
        targets.append(y[mask])
    x, y = np.concatenate(inputs), np.concatenate(targets)
    if len(x) == 0:
        raise ValueError(f"no window with grip usage >= {min_grip} in {len(segments)} segments")
    pred = np.zeros_like(y) if net is None else _predict(net, x)
    err = pred - y
    return {
        name: {
            "rms": float(np.sqrt(np.mean(err[:, i] ** 2))),
            "max": float(np.abs(err[:, i]).max()),
        }
        for i, name in enumerate(STATE_NAMES)
    }


def rollout_errors(
    net: VehicleMLP | None,
    segments: Sequence[Segment],
    history: int,
    steps: int = ROLLOUT_STEPS,
    stride: int = 10,
    *,
    min_grip: float | None = None,
) -> dict[str, Any]:
    """Open-loop errors over ``steps`` steps from windows every ``stride`` steps (batched);
    ``min_grip``: only from starts at that grip usage or above (see :func:`one_step_errors`)."""
    starts = []
    for seg in segments:
        n = len(seg.actions)
        mask = _window_mask(seg, history, min_grip)
        for t0 in range(history - 1, n - steps + 1, stride):
            if mask[t0 - history + 1]:
                starts.append((seg, t0))
    if not starts:
        raise ValueError(f"no segment is long enough for a {steps}-step rollout")
    b = len(starts)
    pair = seg.states.shape[1] + seg.actions.shape[1]
    past = np.zeros((b, (history - 1) * pair))
    state = np.zeros((b, 3))
    actions = np.zeros((steps, b, 2))
    truth = np.zeros((steps, b, 3))
    for i, (seg, t0) in enumerate(starts):
        pairs = np.concatenate([seg.states[:-1], seg.actions], axis=1)
        past[i] = pairs[t0 - history + 1 : t0].ravel()
        state[i] = seg.states[t0]
        actions[:, i] = seg.actions[t0 : t0 + steps]
        truth[:, i] = seg.states[t0 + 1 : t0 + steps + 1]
    preds = np.zeros_like(truth)
    for t in range(steps):
        features = np.concatenate([past, state, actions[t]], axis=1)
        delta = np.zeros_like(state) if net is None else _predict(net, features)
        past = features[:, pair:]
        state = state + delta
        preds[t] = state
    err = preds - truth
    return {
        name: {
            "rms": float(np.sqrt(np.mean(err[..., i] ** 2))),
            "final_rms": float(np.sqrt(np.mean(err[-1, :, i] ** 2))),
        }
        for i, name in enumerate(STATE_NAMES)
    }


def data_hash(segments: Sequence[Segment]) -> str:
    digest = hashlib.sha256()
    for seg in segments:
        digest.update(np.ascontiguousarray(seg.states, dtype=np.float64).tobytes())
        digest.update(np.ascontiguousarray(seg.actions, dtype=np.float64).tobytes())
    return digest.hexdigest()[:16]


def train_and_evaluate(
    train_segments: Sequence[Segment],
    validation_segments: Sequence[Segment],
    history: int,
    config: TrainingConfig = TrainingConfig(),
) -> tuple[VehicleMLP, dict[str, Any]]:
    """Train on the 70 % parts, evaluate on the 30 % parts and on validation."""
    (train_x, train_y), _ = split_windows(train_segments, history)
    start = time.perf_counter()
    net, log = train_mlp(train_x, train_y, history, config)
    seconds = time.perf_counter() - start
    tests = held_out_segments(train_segments)
    report = {
        "history": history,
        "train_windows": len(train_x),
        "train_seconds": seconds,
        "epochs_run": log["epochs_run"],
        "one_step": {
            "test": one_step_errors(net, tests, history),
            "validation": one_step_errors(net, validation_segments, history),
        },
        "rollout": {
            "test": rollout_errors(net, tests, history),
            "validation": rollout_errors(net, validation_segments, history),
        },
        "constant_velocity": {
            "one_step_validation": one_step_errors(None, validation_segments, history),
            "rollout_validation": rollout_errors(None, validation_segments, history),
        },
    }
    return net, report


def error_table(report: dict[str, Any]) -> str:
    """Markdown: ours beside the paper's, one-step RMS / max for test and validation."""
    lines = [
        "| state | ours test RMS / max | paper test RMS / max | ours val RMS / max | "
        "paper val RMS / max | 40-step val RMS (ours) | constant-velocity val RMS |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in STATE_NAMES:
        ot, ov = report["one_step"]["test"][name], report["one_step"]["validation"][name]
        pt, pv = PAPER_ERRORS["test"][name], PAPER_ERRORS["validation"][name]
        roll = report["rollout"]["validation"][name]["rms"]
        cv = report["constant_velocity"]["one_step_validation"][name]["rms"]
        lines.append(
            f"| {name} | {ot['rms']:.4f} / {ot['max']:.4f} | {pt[0]:.4f} / {pt[1]:.4f} | "
            f"{ov['rms']:.4f} / {ov['max']:.4f} | {pv[0]:.4f} / {pv[1]:.4f} | "
            f"{roll:.4f} | {cv:.4f} |"
        )
    return "\n".join(lines)


def sweep_table(reports: Sequence[dict[str, Any]]) -> str:
    """Markdown: validation errors (one step and 40 steps) for each h."""
    lines = [
        "| h | inputs | val one-step RMS v_x / v_y / r | val 40-step RMS v_x / v_y / r | train s |",
        "|---|---|---|---|---|",
    ]
    for rep in reports:
        one = rep["one_step"]["validation"]
        roll = rep["rollout"]["validation"]
        lines.append(
            f"| {rep['history']} | {5 * rep['history']} | "
            + " / ".join(f"{one[n]['rms']:.4f}" for n in STATE_NAMES)
            + " | "
            + " / ".join(f"{roll[n]['rms']:.3f}" for n in STATE_NAMES)
            + f" | {rep['train_seconds']:.0f} |"
        )
    return "\n".join(lines)


def selection_score(report: dict[str, Any]) -> float:
    """Validation error used to choose h: the 40-step RMS, each state scaled by the baseline's."""
    ours, base = report["rollout"]["validation"], report["constant_velocity"]["rollout_validation"]
    return float(sum(ours[n]["rms"] / max(base[n]["rms"], 1e-9) for n in STATE_NAMES))


def plot_predictions(
    net: VehicleMLP,
    segments: Sequence[Segment],
    history: int,
    path: str | Path,
    seconds: float = 60.0,
) -> None:
    """Like the paper's Fig. nn: one-step predictions against truth on a validation run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seg = segments[0]
    n = min(len(seg.actions), round(seconds / 0.1))
    x, _ = make_windows(seg.states[: n + 1], seg.actions[:n], history)
    pred = seg.states[history - 1 : n] + _predict(net, x)
    truth = seg.states[history : n + 1]
    t = np.arange(len(truth)) * 0.1
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for i, (ax, name, unit) in enumerate(
        zip(axes, STATE_NAMES, ("m/s", "m/s", "rad/s"), strict=True)
    ):
        ax.plot(t, truth[:, i], label="plant", lw=1.6)
        ax.plot(t, pred[:, i], "--", label=f"MLP (h={history}), one step", lw=1.2)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower right")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(
        f"Learned model on the validation set ({seg.meta['manoeuvre']}, {seg.meta['direction']})"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(
    out_dir: Path,
    chosen: dict[str, Any],
    sweep: Sequence[dict[str, Any]],
    data_metadata: dict[str, Any],
    total_seconds: float,
) -> str:
    text = (
        f"# Learned vehicle model\n\nChosen h = {chosen['history']} "
        "(lowest validation 40-step error "
        f"relative to the constant-velocity baseline). Training wall time for the sweep: "
        f"{total_seconds:.0f} s.\n\n## Errors (one step, 0.1 s), ours beside the paper's\n\n"
        + error_table(chosen)
        + "\n\n## Sweep over h\n\n"
        + sweep_table(sweep)
        + "\n\n## Data\n\n```json\n"
        + json.dumps(data_metadata, indent=2)
        + "\n```\n"
    )
    (out_dir / "report.md").write_text(text)
    (out_dir / "report.json").write_text(
        json.dumps({"chosen": chosen, "sweep": list(sweep)}, indent=2)
    )
    return text


def run_training(
    train_path: str | Path,
    validation_path: str | Path,
    out_dir: str | Path,
    *,
    histories: Sequence[int] = (1, 2, 4, 8),
    config: TrainingConfig = TrainingConfig(),
    ship_to: str | Path | None = None,
) -> str:
    """The ``train-model`` job: sweep h, pick the best, write report, figure and weights."""
    from smppi_gym.models.vehicle_data import load_segments

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    train, train_meta = load_segments(train_path)
    val, _ = load_segments(validation_path)
    start = time.perf_counter()
    results = [(h, *train_and_evaluate(train, val, h, config)) for h in histories]
    total = time.perf_counter() - start
    sweep = [rep for _, _, rep in results]
    h, net, chosen = min(results, key=lambda item: selection_score(item[2]))
    plot_predictions(net, val, h, out / "predictions.png")
    meta = ModelMetadata(
        history=h,
        state_dim=3,
        action_dim=2,
        dt=0.1,
        plant_hash=str(train_meta.get("plant_hash", "")),
        data_hash=data_hash(train),
        errors={k: chosen[k] for k in ("one_step", "rollout", "constant_velocity")},
        training={**asdict(config), "epochs_run": chosen["epochs_run"], "seconds": total},
    )
    save_model(net, out / "vehicle_mlp", meta)
    if ship_to is not None:
        save_model(net, ship_to, meta)
    return write_report(out, chosen, sweep, train_meta, total)


def load_default_vehicle_model(plant: str | None = None) -> tuple[VehicleMLP, ModelMetadata]:
    """The weights shipped in the package (``smppi_gym/models/weights/vehicle_mlp``)."""
    return load_model(DEFAULT_WEIGHTS, plant_hash=plant)


def load_vehicle_variant(name: str, plant: str | None = None) -> tuple[VehicleMLP, ModelMetadata]:
    """A shipped variant by name (:data:`VARIANT_WEIGHTS`); ``ValueError`` for another name."""
    if name not in VARIANT_WEIGHTS:
        raise ValueError(f"variant must be one of {sorted(VARIANT_WEIGHTS)}, got {name!r}")
    return load_model(VARIANT_WEIGHTS[name], plant_hash=plant)


def trajectory_errors(
    net: VehicleMLP, segments: Sequence[Segment], *, min_grip: float | None = None
) -> dict[str, Any]:
    """One-step and :data:`TRAJECTORY_STEPS`-step RMS errors (every start) of ``net`` on
    ``segments``, optionally only from states at ``min_grip`` grip usage or above."""
    h = net.history
    return {
        "one_step": one_step_errors(net, segments, h, min_grip=min_grip),
        "ten_step": rollout_errors(net, segments, h, TRAJECTORY_STEPS, 1, min_grip=min_grip),
    }


def trajectory_error_table(rows: Sequence[tuple[str, str, dict[str, Any]]]) -> str:
    """Markdown: ``(model, data set, trajectory_errors(...))`` rows, then the paper's
    one-step figures (it gives no multi-step ones)."""
    lines = [
        "| model | data | one-step RMS v_x / v_y / r | "
        f"{TRAJECTORY_STEPS}-step RMS v_x / v_y / r |",
        "|---|---|---|---|",
    ]
    for model, data, err in rows:
        one = " / ".join(f"{err['one_step'][n]['rms']:.4f}" for n in STATE_NAMES)
        ten = " / ".join(f"{err['ten_step'][n]['rms']:.3f}" for n in STATE_NAMES)
        lines.append(f"| {model} | {data} | {one} | {ten} |")
    for split in ("test", "validation"):
        paper = " / ".join(f"{PAPER_ERRORS[split][n][0]:.4f}" for n in STATE_NAMES)
        lines.append(f"| paper (CarMaker) | {split} | {paper} | - |")
    return "\n".join(lines)
