"""The learned vehicle model as a controller's batched dynamics model (paper section V-B).

As a controller's dynamics model (:class:`LearnedVehicleModel`, a
:class:`~smppi_gym.models.vehicle_mlp.VehicleMLP` inside) the planning state is

    [X, Y, psi, v_x, v_y, r, (x, a) of the h - 1 previous steps, oldest first]

so the history travels with each of the K samples; the pose is integrated from the predicted
velocities (midpoint rule), so a cost map can be looked up along the rollout.

A friction-aware net's planning state ends in the friction at the four look-ahead points of
:data:`~smppi_gym.envs.kart.spaces.LOOKAHEAD` (from the ``paper_mu`` observation) and the
distance travelled since the plan's start, ``d``; each step reads
``mu_t = interp(LOOKAHEAD, ahead, d_t)`` (linear, held beyond 40 m) and advances
``d_{t+1} = d_t + v_x,t dt`` (:func:`friction_along_path`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numba
import numpy as np
import torch

from smppi_gym.models.vehicle_mlp import VehicleMLP, fold_layers
from smppi_gym.parallel import blocks_for, map_blocks

POSE_DIM = 3
FRICTION_LOOKAHEAD = (0.0, 10.0, 20.0, 40.0)
"""m along the path: where the friction-aware planning state's four friction values lie (the
kart observation's ``LOOKAHEAD``; a test holds the two equal, the models layer cannot import
the envs')."""
FRICTION_STATE = len(FRICTION_LOOKAHEAD) + 1
"""Entries the friction-aware planning state adds: the friction ahead and the distance."""


def friction_along_path(ahead: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
    """The road friction ``(K,)`` at ``distance`` ``(K,)`` m along each path, linear between
    the values ``ahead`` ``(K, 4)`` at :data:`FRICTION_LOOKAHEAD` and held beyond its ends:
    ``ahead_0 + sum_j slope_j clamp(d - p_j, 0, p_{j+1} - p_j)`` (the form the fused rollout
    computes in place)."""
    points = FRICTION_LOOKAHEAD
    mu = ahead[:, 0]
    for j in range(len(points) - 1):
        width = points[j + 1] - points[j]
        slope = (ahead[:, j + 1] - ahead[:, j]) / width
        mu = mu + slope * (distance - points[j]).clamp(0.0, width)
    return mu


class LearnedVehicleModel:
    """A :class:`VehicleMLP` as the controller's batched dynamics model.

    Planning state ``(K, 6 + 5 (h - 1) [+ 5])``: pose, velocities, the previous ``h - 1`` pairs
    and, for a friction-aware net, the friction at the four look-ahead points and the distance
    travelled (see the module docstring).
    """

    def __init__(
        self,
        net: VehicleMLP,
        *,
        dt: float = 0.1,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> None:
        self.net = net.to(device=device, dtype=dtype).eval()
        self.dt = dt
        self.history = net.history
        self.friction = net.friction
        self.pair = net.state_dim + net.action_dim
        self.history_size = self.pair * (net.history - 1)
        self.state_size = (
            POSE_DIM + net.state_dim + self.history_size + FRICTION_STATE * self.friction
        )
        self.layers = fold_layers(self.net)
        augmented = augment_layers(self.layers, self.history, self.pair, self.friction)
        # Each hidden layer as (out + 1, in + 1): its augmented weights and a row that passes on
        # the input's 1 that its bias weighs (the first pair's, then the last entry), so that
        # every hidden output ends in the 1 the next layer's bias weighs.
        ones = [self.pair + self.friction] + [w.shape[0] - 1 for w in augmented[1:-1]]
        self.hidden_layers = [
            torch.cat((w.T, _unit_row(w.shape[0], one, w)), dim=0).contiguous()
            for w, one in zip(augmented[:-1], ones, strict=True)
        ]
        self.output_layer = augmented[-1].T.contiguous()  # (out, in + 1)
        # The hidden layers' products for a block of ONEDNN_MIN_SAMPLES or more.
        self._linear = (
            _LINEAR_ONEDNN
            if torch.device(device).type == "cpu" and dtype == torch.float32 and _has_onednn()
            else _LINEAR_MM
        )
        self._buffers: list[dict[str, torch.Tensor]] = []  # one scratch set per sample block

    def predict_change(
        self, features: torch.Tensor, out: list[torch.Tensor] | None = None
    ) -> torch.Tensor:
        """Raw features ``(K, n)`` -> state change ``(K, |x|)`` through the folded layers.

        ``out``: one preallocated ``(K, width)`` buffer per layer (inference mode only), so a
        rollout allocates nothing per step.
        """
        z = features
        last = len(self.layers) - 1
        for i, (weight, bias) in enumerate(self.layers):
            z = (
                torch.addmm(bias, z, weight)
                if out is None
                else torch.addmm(bias, z, weight, out=out[i])
            )
            if i < last:
                z = z.relu_() if torch.is_inference_mode_enabled() else torch.relu(z)
        return z

    def step(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``(K, state_size), (K, 2) -> (K, state_size)``."""
        pose, vel = states[:, :3], states[:, 3:6]
        past = states[:, 6 : 6 + self.history_size]
        features = torch.cat((past, vel, actions), dim=1)
        if self.friction:
            ahead, distance = states[:, -FRICTION_STATE:-1], states[:, -1]
            mu = friction_along_path(ahead, distance)
            delta = self.predict_change(torch.cat((features, mu[:, None]), dim=1))
        else:
            delta = self.predict_change(features)
        mid = vel + 0.5 * delta
        psi_mid = pose[:, 2] + (0.5 * self.dt) * mid[:, 2]
        cos, sin = torch.cos(psi_mid), torch.sin(psi_mid)
        v_x, v_y = mid[:, 0], mid[:, 1]
        rates = torch.stack((v_x * cos - v_y * sin, v_x * sin + v_y * cos, mid[:, 2]), dim=1)
        parts = [pose + rates * self.dt, vel + delta, features[:, self.pair :]]
        if self.friction:
            parts += [ahead, (distance + vel[:, 0] * self.dt)[:, None]]
        return torch.cat(parts, dim=1)

    @staticmethod
    def _buffer(
        buffers: dict[str, torch.Tensor],
        name: str,
        shape: tuple[int, ...],
        like: torch.Tensor,
        *,
        ones_column: bool = False,
    ) -> torch.Tensor:
        """A reused scratch tensor of ``buffers`` (reallocated only when the shape, dtype or
        device change); ``ones_column``: its last column (``[..., -1]``) is set to 1 when it is
        made (nothing writes there)."""
        buf = buffers.get(name)
        if buf is None or (buf.shape, buf.dtype, buf.device) != (shape, like.dtype, like.device):
            buf = buffers[name] = torch.empty(shape, dtype=like.dtype, device=like.device)
            if ones_column:
                buf[..., -1] = 1.0
        return buf

    def _friction_terms(self, state: torch.Tensor, dtype: np.dtype) -> np.ndarray:
        """:func:`friction_along_path` of one planning state as ``[ahead_0, p_j, width_j,
        slope_j, ...]`` ``(1 + 3 n,)`` over the non-flat pieces only (a flat road costs nothing
        per step), in the rollout's ``dtype``, on the host whatever the rollout's device."""
        ahead: list[float] = state[-FRICTION_STATE:-1].tolist()
        points, terms = FRICTION_LOOKAHEAD, [ahead[0]]
        for j in range(len(points) - 1):
            width = points[j + 1] - points[j]
            slope = (ahead[j + 1] - ahead[j]) / width
            if slope != 0.0:
                terms += [points[j], width, slope]
        return np.array(terms, dtype=dtype)

    @torch.inference_mode()
    def rollout(
        self,
        state: torch.Tensor,
        actions: torch.Tensor,
        running_cost: Callable[[torch.Tensor, torch.Tensor, int], torch.Tensor],
        terminal_cost: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Total cost ``(K,)`` of the action sequences ``actions`` ``(K, T, 2)`` from one
        planning state ``state`` ``(state_size,)``: the sum over t of
        ``running_cost(x_{t+1}, a_t, t)`` (plus ``terminal_cost(x_T)``), the function of
        stepping :meth:`step` T times (equal to float rounding), in fewer and cheaper ops.

        - The state-action pairs of all K samples live in one ``(K, T + h - 1, 6 [+ 1])``
          buffer that holds the history, the sampled actions and, step by step, the predicted
          velocities (and, friction-aware, the friction along each path), each pair followed
          by a 1. The network's input at step t is columns t..t+h-1 of it, a ``(K, h (6 [+
          1]))`` view: nothing is concatenated, shifted or copied per step.
        - The biases ride in the weights (:func:`augment_layers`) against those ones, and each
          hidden layer has one more output, a constant 1 for the next layer's bias, so every
          layer is one matrix product with the ReLU fused in (:data:`_LINEAR_ONEDNN`: oneDNN's
          ``linear`` on the CPU in float32, whose AVX-512 kernels run these narrow layers
          1.6-1.9x faster than the ``mm`` of the BLAS, to the same bits). The hidden layers
          run sample-major, ``(K, width)``, but the last one writes its output
          feature-major, ``(width, K)`` (the product with the roles of weights and input
          swapped), so that the output layer's ``mm`` and everything after it see each
          per-sample quantity (a pose coordinate, a velocity) as one contiguous row.
        - On the CPU the samples are split into as many blocks as torch has threads (none under
          :data:`~smppi_gym.parallel.MIN_BLOCK_SAMPLES`), rolled out at once on that many
          threads with one torch thread each (:func:`~smppi_gym.parallel.map_blocks`: these
          narrow ops gain nothing from torch's own threads, the blocks do), each block with its
          own buffers; ``running_cost`` and ``terminal_cost`` are then called from several
          threads at once on disjoint samples (:class:`~smppi_gym.envs.kart.task.KartCost` is
          safe so). The result does not depend on the blocking.
        - After the network, one compiled pass per step (:meth:`_advance`) moves every
          sample's pose and velocities and writes the next pair row (velocities and, friction-
          aware, the friction at the distance travelled): some twenty-five tensor ops less.
        - The cost sees ``(K, 6)`` states ``[X, Y, psi, v_x, v_y, r]`` (a transposed view of the
          ``(6, K)`` frame: the planning state without its history, which no running cost
          reads) and ``(K, 2)`` actions (views); the terminal cost gets the full planning state.
        """
        k = actions.shape[0]
        blocks = blocks_for(k, actions.device)
        while len(self._buffers) < blocks:
            self._buffers.append({})

        def block(i: int, start: int, stop: int) -> torch.Tensor:
            return self._rollout_block(
                self._buffers[i],
                state,
                actions[start:stop],
                running_cost,
                terminal_cost,
            )

        parts = map_blocks(block, k, blocks)
        return parts[0] if blocks == 1 else torch.cat(parts)

    def _rollout_block(
        self,
        buffers: dict[str, torch.Tensor],
        state: torch.Tensor,
        actions: torch.Tensor,
        running_cost: Callable[[torch.Tensor, torch.Tensor, int], torch.Tensor],
        terminal_cost: Callable[[torch.Tensor], torch.Tensor] | None,
    ) -> torch.Tensor:
        """:meth:`rollout` of one block of samples, with the scratch tensors of ``buffers``."""
        k, horizon = actions.shape[0], actions.shape[1]
        h, nx, like = self.history, self.net.state_dim, actions
        rows = self.pair + self.friction + 1
        pairs = self._buffer(buffers, "pairs", (k, horizon + h - 1, rows), like, ones_column=True)
        frame = self._buffer(buffers, "frame", (POSE_DIM + nx, k), like)
        delta = self._buffer(buffers, "delta", (nx, k), like)
        state = state.to(like.dtype)
        past = state[POSE_DIM + nx :][: self.history_size].view(h - 1, self.pair)
        pairs[:, : h - 1, : self.pair] = past
        distance = self._buffer(buffers, "distance", (k * self.friction,), like)
        np_dtype = np.dtype(str(like.dtype).removeprefix("torch."))
        friction = np.empty(0, dtype=np_dtype)
        if self.friction:
            # The first layer weighs only the newest pair's friction; zero, not unwritten memory
            # (0 * NaN is NaN), in the history's.
            pairs[:, : h - 1, self.pair] = 0.0
            distance.fill_(float(state[-1]))
            friction = self._friction_terms(state, np_dtype)
            scalar = np_dtype.type
            mu_0 = _friction_at(scalar(float(state[-1])), friction, scalar(0))
            pairs[:, h - 1, self.pair] = float(mu_0)
        pairs[:, h - 1, :nx] = state[POSE_DIM : POSE_DIM + nx]
        pairs[:, h - 1 :, nx : self.pair] = actions
        frame.copy_(state[: POSE_DIM + nx, None].expand(-1, k))
        advance = self._advance(frame, delta, pairs, distance, friction)
        linear, linear_swapped = self._linear if k >= ONEDNN_MIN_SAMPLES else _LINEAR_MM
        *sample_major, last_hidden = self.hidden_layers
        total: torch.Tensor | None = None
        for t in range(horizon):
            z = pairs[:, t : t + h].view(k, h * rows)
            for weight in sample_major:
                z = linear(z, weight)
            torch.mm(self.output_layer, linear_swapped(last_hidden, z), out=delta)
            advance(t + h if t + 1 < horizon else None)
            cost = running_cost(frame.T, actions[:, t], t)
            total = cost.clone() if total is None else total.add_(cost)
        assert total is not None  # T >= 1
        if terminal_cost is not None:
            history = pairs[:, horizon : horizon + h - 1, : self.pair]
            parts = [frame.T, history.reshape(k, -1)]
            if self.friction:
                parts += [state[-FRICTION_STATE:-1].expand(k, -1), distance[:, None]]
            total.add_(terminal_cost(torch.cat(parts, dim=1)))
        return total

    def _advance(
        self,
        frame: torch.Tensor,
        delta: torch.Tensor,
        pairs: torch.Tensor,
        distance: torch.Tensor,
        friction: np.ndarray,
        compiled: bool | None = None,
    ) -> Callable[[int | None], None]:
        """One rollout step after the network, as ``advance(row)``: the midpoint rule of
        :meth:`step` on the ``(6, K)`` frame in place, given the predicted change ``delta``
        ``(3, K)``; then, unless ``row`` is None (the last step), the new velocities into
        ``pairs[:, row]``. Friction-aware (``friction``: :meth:`_friction_terms`, else empty):
        ``distance`` ``(K,)`` advances by the step's v_x dt and the friction there goes into
        ``pairs[:, row]`` too.

        On the CPU (``compiled=None``) one compiled pass over K (:func:`_advance_into`);
        else term by term in tensor ops into reused rows (some twenty-five passes over K)."""
        dt, nx, pair = self.dt, self.net.state_dim, self.pair
        if frame.device.type == "cpu" if compiled is None else compiled:
            frame_np, delta_np, pairs_np = frame.numpy(), delta.numpy(), pairs.numpy()
            distance_np = distance.numpy()
            # In the frame's dtype, as the tensor ops take their scalars.
            factors = np.array([0.5, dt, 0.5 * dt, 0.0], dtype=frame_np.dtype)
            # Pair columns as (rows, K) views, as the frame is laid out.
            no_row = pairs_np[:, 0, :0].T

            def advance_compiled(row: int | None) -> None:
                next_row = no_row if row is None else pairs_np[:, row].T
                _advance_into(frame_np, delta_np, factors, next_row, distance_np, friction)

            return advance_compiled
        pose, vel = frame[:POSE_DIM], frame[POSE_DIM:]
        mid = torch.empty_like(delta)
        psi_mid, cos, sin, tmp = delta.new_empty((4, delta.shape[1])).unbind(0)
        terms = friction[1:].reshape(-1, 3).tolist()

        def advance(row: int | None) -> None:
            if self.friction:
                distance.add_(vel[0], alpha=dt)
            torch.add(vel, delta, alpha=0.5, out=mid)
            torch.add(pose[2], mid[2], alpha=0.5 * dt, out=psi_mid)
            torch.cos(psi_mid, out=cos)
            torch.sin(psi_mid, out=sin)
            v_x, v_y = mid[0], mid[1]
            torch.mul(v_x, cos, out=tmp).sub_(v_y * sin)
            pose[0].add_(tmp.mul_(dt))
            torch.mul(v_x, sin, out=tmp).add_(v_y * cos)
            pose[1].add_(tmp.mul_(dt))
            pose[2].add_(mid[2] * dt)
            vel.add_(delta)
            if row is None:
                return
            pairs[:, row, :nx] = vel.T
            if self.friction:  # the friction at the distance travelled, for the next step
                mu = pairs[:, row, pair].fill_(float(friction[0]))
                for point, width, slope in terms:
                    mu.add_(torch.sub(distance, point, out=tmp).clamp_(0.0, width), alpha=slope)

        return advance


@numba.njit(cache=True, fastmath={"contract"}, error_model="numpy")
def _friction_at(distance: float, friction: np.ndarray, zero: float) -> float:
    """:func:`friction_along_path` at ``distance`` from :meth:`LearnedVehicleModel._friction_terms`
    ``friction`` ``[ahead_0, p_j, width_j, slope_j, ...]``, in its dtype (``zero`` is 0 in it).

    In the tensor ops' arithmetic, so a float32 rollout's friction is theirs bit for bit: the
    sum runs in the array's dtype, each piece added as one fused multiply-add (``contract``), as
    torch's vectorised ``add_(x, alpha=slope)`` does."""
    mu = friction[0]
    for j in range(1, len(friction), 3):
        mu += friction[j + 2] * min(max(distance - friction[j], zero), friction[j + 1])
    return mu


@numba.njit(cache=True, fastmath={"contract"})
def _travel(distance: float, v_x: float, dt: float) -> float:
    """``distance + v_x dt`` as one fused multiply-add, as torch's ``add_(v_x, alpha=dt)``."""
    return distance + v_x * dt


@numba.njit(cache=True, inline="always")
def _pose_step_at(frame: np.ndarray, delta: np.ndarray, factors: np.ndarray, k: int) -> None:
    """:meth:`LearnedVehicleModel.step`'s pose and velocity update of sample ``k`` of ``frame``
    ``(6, K)`` in place, from ``delta`` ``(3, K)``, with ``factors`` = ``[0.5, dt, dt / 2, ...]``
    in the frame's dtype, in the order of the tensor ops (float64 agrees with them to the last
    bits, float32 to its rounding: the sine and cosine are libm's, not torch's)."""
    half, step, half_step = factors[0], factors[1], factors[2]
    v_x = frame[3, k] + half * delta[0, k]
    v_y = frame[4, k] + half * delta[1, k]
    r = frame[5, k] + half * delta[2, k]
    psi_mid = frame[2, k] + half_step * r
    cos, sin = math.cos(psi_mid), math.sin(psi_mid)
    frame[0, k] += (v_x * cos - v_y * sin) * step
    frame[1, k] += (v_x * sin + v_y * cos) * step
    frame[2, k] += r * step
    frame[3, k] += delta[0, k]
    frame[4, k] += delta[1, k]
    frame[5, k] += delta[2, k]


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _advance_into(
    frame: np.ndarray,
    delta: np.ndarray,
    factors: np.ndarray,
    next_row: np.ndarray,
    distance: np.ndarray,
    friction: np.ndarray,
) -> None:
    """:meth:`LearnedVehicleModel._advance` for every sample: ``next_row`` is ``pairs[:, row]``
    as a ``(rows, K)`` view, or has no rows at the last step; ``distance`` and ``friction`` are
    empty for a friction-blind model.

    Three passes over the samples, not one: the pose step alone in its loop runs 3.6x faster
    than with the distance and the next row's writes in the same loop (K = 10000: 6.3 against
    17.9 ms per act of 40 steps), and no result depends on the order (the distance reads v_x
    before the step, so it goes first)."""
    samples = frame.shape[1]
    if friction.shape[0] > 0:
        for k in range(samples):
            distance[k] = _travel(distance[k], frame[3, k], factors[1])
    for k in range(samples):
        _pose_step_at(frame, delta, factors, k)
    if next_row.shape[0] > 0:
        for k in range(samples):
            next_row[0, k] = frame[3, k]
            next_row[1, k] = frame[4, k]
            next_row[2, k] = frame[5, k]
        if friction.shape[0] > 0:  # the friction row, before the ones
            row = next_row.shape[0] - 2
            for k in range(samples):
                next_row[row, k] = _friction_at(distance[k], friction, factors[3])


def augment_layers(
    layers: list[tuple[torch.Tensor, torch.Tensor]],
    history: int,
    pair: int,
    friction: bool = False,
) -> list[torch.Tensor]:
    """Folded ``(weight (in, out), bias (out,))`` layers as ``(in + 1, out)`` matrices with the
    bias as the last row, for inputs that end in a constant 1 (see
    :meth:`LearnedVehicleModel.rollout`). The first layer reads ``h`` pair rows, each followed
    (``friction``: by a friction column, then) by a 1: its bias sits on the first row's 1, the
    friction weight on the newest row's friction column, zeros on the others."""
    first_w, first_b = layers[0]
    out = first_w.shape[1]
    zero = first_w.new_zeros(1, out)
    rows = []
    for j in range(history):
        rows.append(first_w[j * pair : (j + 1) * pair])
        if friction:
            mu_row = history * pair
            rows.append(first_w[mu_row : mu_row + 1] if j == history - 1 else zero)
        rows.append(first_b[None] if j == 0 else zero)
    augmented = [torch.cat(rows, dim=0)]
    augmented += [torch.cat((w, b[None]), dim=0) for w, b in layers[1:]]
    return [w.contiguous() for w in augmented]


def _unit_row(size: int, index: int, like: torch.Tensor) -> torch.Tensor:
    """A ``(1, size)`` row of zeros with a 1 at ``index``: the weights of an output that
    repeats the input's entry ``index`` (a 1, so the ReLU keeps it)."""
    row = like.new_zeros(1, size)
    row[0, index] = 1.0
    return row


Linear = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def _mm_relu(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return torch.mm(x, weight.T).clamp_min_(0.0)


def _mm_relu_swapped(weight: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return torch.mm(weight, x.T).clamp_min_(0.0)


def _onednn_relu(x: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return torch.ops.mkldnn._linear_pointwise(x, weight, None, "relu", [], "")


def _onednn_relu_swapped(weight: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return torch.ops.mkldnn._linear_pointwise(weight, x, None, "relu", [], "")


_LINEAR_MM: tuple[Linear, Linear] = (_mm_relu, _mm_relu_swapped)
"""A hidden layer as ``relu(x W')`` ``(K, out)`` from sample-major ``x`` ``(K, in)`` and
weights ``W`` ``(out, in)``, and as ``relu(W x')`` ``(out, K)``: torch's ``mm`` (any device)."""

ONEDNN_MIN_SAMPLES = 1000
"""Sample blocks this large or larger take :data:`_LINEAR_ONEDNN`; smaller ones the ``mm``,
where oneDNN's cost per call (some 10 us more) outweighs its faster arithmetic: a 40-step kart
rollout of 250 samples takes 2.8 ms through oneDNN against 2.1 through the ``mm``, of 1000
samples 4.8 against 5.6 (one thread, AMD Zen 5). The two give the same bits."""

_LINEAR_ONEDNN: tuple[Linear, Linear] = (_onednn_relu, _onednn_relu_swapped)
""":data:`_LINEAR_MM` through oneDNN's ``linear`` with the ReLU fused (the op torch's inductor
emits for a CPU linear layer), for float32 on the CPU. Measured against the ``mm`` on the
kart net's layers (5000 samples, one thread, AMD Zen 5): the 44 x 23 layer 131 -> 80 us, the
66 x 45 one 372 -> 192 us (swapped), with the same results bit for bit: both accumulate each
output as one chain of fused multiply-adds in input order."""


def _has_onednn() -> bool:
    """Whether this torch has the oneDNN ``linear`` op (every x86 and ARM build on PyPI)."""
    return torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_linear_pointwise")
