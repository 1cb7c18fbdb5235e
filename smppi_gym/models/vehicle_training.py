"""Train and evaluate the learned vehicle model; write the error tables, the figure and weights.

Split: each training segment's first 70 % of windows train the model, the last 30 % test it
(chronological, so no test window overlaps a training window of the same run). Early stopping
holds out part of the training windows (:class:`~smppi_gym.models.vehicle_mlp.TrainingConfig`).
Errors are reported for v_x (m/s), v_y (m/s) and r (rad/s):

- one step: the predicted state after 0.1 s from true history, RMS and maximum absolute error;
- 40 steps open loop: from true history, the model rolls forward on its own predictions under
  the recorded actions; RMS over all 40 predicted steps and the error at step 40.

A friction-aware net (``VehicleMLP.friction``, ``train-model --friction``) reads each step's
recorded road friction (:func:`road_friction`) in every one of these. Its h is chosen on the
test split (the training frictions' held-out tails), not on the validation set, which is driven
on the validation friction that stays held out for the closed-loop evaluation.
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
from smppi_gym.models.vehicle_mlp import TrainingConfig, VehicleMLP, make_windows, train_mlp
from smppi_gym.models.vehicle_mlp_files import ModelMetadata, load_model, save_model

STATE_NAMES = ("v_x", "v_y", "r")
ROLLOUT_STEPS = 40
GRAVITY = 9.81
TRAIN_FRACTION = 0.7
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
DEFAULT_WEIGHTS = WEIGHTS_DIR / "vehicle_mlp.pt"
FRICTION_WEIGHTS = WEIGHTS_DIR / "vehicle_mlp_mu.pt"
FRICTION_LOW_WEIGHTS = WEIGHTS_DIR / "vehicle_mlp_mu_low.pt"
VARIANT_WEIGHTS = {
    "default": DEFAULT_WEIGHTS,
    "paper": WEIGHTS_DIR / "vehicle_mlp_paper.pt",
    "friction": FRICTION_WEIGHTS,
    "friction_low": FRICTION_LOW_WEIGHTS,
}
"""The shipped model variants: ``default`` (what :func:`load_default_vehicle_model` loads: the
manoeuvres plus the limit circles, friction-blind), ``paper`` (the paper's protocol: manoeuvre
data only), ``friction`` (beyond the paper: the default's data, and the road friction as an
input; it plans from the ``paper_mu`` observation) and ``friction_low`` (the same recipe on
that data plus the manoeuvres and limit circles at mu = 0.3 and 0.35,
:data:`~smppi_gym.studies.vehicle_data.LOW_GRIP_MU`)."""
TRAJECTORY_STEPS = 10
NEAR_LIMIT = 0.8
"""Grip usage ``|v_x r| / (mu g)`` from which a state counts as near the limit."""

# The paper's table (CarMaker data): RMS / max error, test and validation.
PAPER_ERRORS = {
    "test": {"v_x": (0.0311, 0.5530), "v_y": (0.0216, 0.4723), "r": (0.0175, 0.2506)},
    "validation": {"v_x": (0.0252, 0.3744), "v_y": (0.0136, 0.1500), "r": (0.0123, 0.1400)},
}


def road_friction(segment: Segment) -> np.ndarray:
    """``(N + 1,)`` the road friction under the car at each state, from ``meta["mu_trace"]``
    or, for a uniform road, ``meta["mu"]``; ``ValueError`` when the segment has neither."""
    mu: Any = segment.meta.get("mu_trace", segment.meta.get("mu"))
    if isinstance(mu, str) or mu is None:
        raise ValueError(
            f"segment {segment.meta.get('manoeuvre')!r} has no numeric friction "
            f"(meta 'mu_trace' or 'mu'), got {mu!r}"
        )
    return np.broadcast_to(np.asarray(mu, np.float64), (len(segment.states),))


def segment_windows(
    segment: Segment, history: int, friction: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`make_windows` of one segment, with its road friction for a friction-aware net."""
    mu = road_friction(segment) if friction else None
    return make_windows(segment.states, segment.actions, history, mu)


def _friction(net: VehicleMLP | None) -> bool:
    return net is not None and net.friction


def split_windows(
    segments: Sequence[Segment],
    history: int,
    train_fraction: float = TRAIN_FRACTION,
    friction: bool = False,
) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """(train inputs, targets), (test inputs, targets): chronological per segment; a segment
    whose ``meta["train_all"]`` is true (closed-loop data aggregation) trains on all windows."""
    train_x, train_y, test_x, test_y = [], [], [], []
    for seg in segments:
        x, y = segment_windows(seg, history, friction)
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
        meta = dict(seg.meta)
        if "mu_trace" in meta:  # one value per state, like the states
            meta["mu_trace"] = meta["mu_trace"][cut:]
        out.append(Segment(seg.states[cut:], seg.actions[cut:], seg.poses[cut:], meta))
    return out


def _predict(net: VehicleMLP, inputs: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        return net(torch.as_tensor(inputs, dtype=torch.float32)).numpy().astype(np.float64)


def grip_usage(segment: Segment, gravity: float = GRAVITY) -> np.ndarray:
    """``(N + 1,)`` lateral acceleration over the grip limit, ``|v_x r| / (mu g)``, at each state
    (steady-state ``a_y = v_x r``), with the road friction of :func:`road_friction`."""
    mu = road_friction(segment)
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
        x, y = segment_windows(s, history, _friction(net))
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
    mu = np.zeros((steps, b, 1 if _friction(net) else 0))
    for i, (seg, t0) in enumerate(starts):
        pairs = np.concatenate([seg.states[:-1], seg.actions], axis=1)
        past[i] = pairs[t0 - history + 1 : t0].ravel()
        state[i] = seg.states[t0]
        actions[:, i] = seg.actions[t0 : t0 + steps]
        truth[:, i] = seg.states[t0 + 1 : t0 + steps + 1]
        if _friction(net):  # the recorded friction of each step, as the plant had it
            mu[:, i, 0] = road_friction(seg)[t0 : t0 + steps]
    preds = np.zeros_like(truth)
    for t in range(steps):
        features = np.concatenate([past, state, actions[t]], axis=1)
        delta = np.zeros_like(state) if net is None else _predict(net, np.hstack([features, mu[t]]))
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
    *,
    friction: bool = False,
) -> tuple[VehicleMLP, dict[str, Any]]:
    """Train on the 70 % parts, evaluate on the 30 % parts (all of them and, as
    ``near_limit_test``, from states at :data:`NEAR_LIMIT` grip usage or above) and on
    validation."""
    (train_x, train_y), _ = split_windows(train_segments, history, friction=friction)
    start = time.perf_counter()
    net, log = train_mlp(train_x, train_y, history, config, friction=friction)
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
            "rollout_test": rollout_errors(None, tests, history),
        },
        "near_limit_test": _near_limit_errors(net, tests),
        "friction_input": friction,
    }
    return net, report


def _near_limit_errors(net: VehicleMLP, segments: Sequence[Segment]) -> dict[str, Any] | None:
    """:func:`trajectory_errors` from states at :data:`NEAR_LIMIT` grip usage or above; ``None``
    when the segments hold no such state (or none long enough for the 10-step windows)."""
    try:
        return trajectory_errors(net, segments, min_grip=NEAR_LIMIT)
    except ValueError:
        return None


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
    """Markdown: for each h, the validation errors (one step and 40 steps), the test split's
    40-step error and the test split's errors from states near the limit (one and 10 steps)."""
    lines = [
        "| h | inputs | val one-step RMS v_x / v_y / r | val 40-step RMS v_x / v_y / r | "
        "test 40-step RMS | test grip >= 0.8 one-step RMS | test grip >= 0.8 10-step RMS | "
        "train s |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def rms(errors: dict[str, Any], digits: int) -> str:
        return " / ".join(f"{errors[n]['rms']:.{digits}f}" for n in STATE_NAMES)

    for rep in reports:
        near = rep["near_limit_test"]
        inputs = 5 * rep["history"] + int(rep.get("friction_input", False))
        near_cells = f"{rms(near['one_step'], 4)} | {rms(near['ten_step'], 3)}" if near else "- | -"
        lines.append(
            f"| {rep['history']} | {inputs} | {rms(rep['one_step']['validation'], 4)} | "
            f"{rms(rep['rollout']['validation'], 3)} | {rms(rep['rollout']['test'], 3)} | "
            f"{near_cells} | "
            f"{rep['train_seconds']:.0f} |"
        )
    return "\n".join(lines)


def selection_score(report: dict[str, Any], split: str = "validation") -> float:
    """The error used to choose h: the 40-step RMS on ``split`` (``"validation"`` or
    ``"test"``), each state scaled by the constant-velocity baseline's."""
    ours, base = report["rollout"][split], report["constant_velocity"][f"rollout_{split}"]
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
    x = segment_windows(seg, history, net.friction)[0][: n - history + 1]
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
    split: str = "validation",
) -> str:
    kind = "friction-aware " if chosen.get("friction_input") else ""
    text = (
        f"# Learned vehicle model ({kind}history MLP)\n\nChosen h = {chosen['history']} "
        f"(lowest {split} 40-step error "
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
    friction: bool = False,
) -> str:
    """The ``train-model`` job: sweep h, pick the best, write report, figure and weights;
    ``friction``: friction-aware nets, h chosen on the test split (module docstring)."""
    from smppi_gym.models.vehicle_data import load_segments

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    train, train_meta = load_segments(train_path)
    val, _ = load_segments(validation_path)
    start = time.perf_counter()
    results = [
        (h, *train_and_evaluate(train, val, h, config, friction=friction)) for h in histories
    ]
    total = time.perf_counter() - start
    sweep = [rep for _, _, rep in results]
    split = "test" if friction else "validation"
    h, net, chosen = min(results, key=lambda item: selection_score(item[2], split))
    plot_predictions(net, val, h, out / "predictions.png")
    meta = ModelMetadata(
        history=h,
        state_dim=3,
        action_dim=2,
        dt=0.1,
        plant_hash=str(train_meta.get("plant_hash", "")),
        data_hash=data_hash(train),
        errors={
            k: chosen[k] for k in ("one_step", "rollout", "constant_velocity", "near_limit_test")
        },
        training={
            **asdict(config),
            "epochs_run": chosen["epochs_run"],
            "seconds": total,
            "selected_on": split,
        },
        friction_input=friction,
    )
    save_model(net, out / ("vehicle_mlp_mu" if friction else "vehicle_mlp"), meta)
    if ship_to is not None:
        save_model(net, ship_to, meta)
    return write_report(out, chosen, sweep, train_meta, total, split)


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
