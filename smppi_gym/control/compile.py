"""The rollout through ``torch.compile``: the whole horizon as one graph, plus the graph pass that
lets inductor vectorise it.

The callables' signatures (batched over the K samples; see :mod:`smppi_gym.control.controllers`):

- ``Dynamics``: ``(states (K, n), actions (K, m)) -> next_states (K, n)``
- ``RunningCost``: ``(states (K, n), actions (K, m), t: int) -> (K,)``
- ``TerminalCost``: ``(states (K, n)) -> (K,)``
- ``Rollout``: ``(state (n,), actions (K, T, m)) -> state cost (K,)``
"""

from __future__ import annotations

import operator
import types
from collections.abc import Callable
from typing import Any

import torch

Dynamics = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
RunningCost = Callable[[torch.Tensor, torch.Tensor, int], torch.Tensor]
TerminalCost = Callable[[torch.Tensor], torch.Tensor]

Rollout = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def _cat_read(node: torch.fx.Node) -> tuple[Any, Any, Any, Any] | None:
    """``(source, dim, start, stop)`` if ``node`` reads a range along ``dim`` of ``source``:
    ``select(source, dim, i)`` and ``unbind(source, dim)[i]`` (``stop`` is ``None``), or
    ``slice(source, dim, start, stop)`` with step 1; else ``None``."""
    aten = torch.ops.aten
    args: Any = node.args
    if node.target is aten.select.int:
        return args[0], args[1], args[2], None
    if node.target is aten.slice.Tensor:
        # slice.Tensor(self, dim=0, start=None, end=None, step=1)
        sargs: Any = (*args[1:], *(0, None, None, 1)[len(args) - 1 :])
        dim, start, stop, step = sargs
        return (args[0], dim, start or 0, stop) if step == 1 and stop is not None else None
    if node.target is operator.getitem:
        unbind = args[0]
        if isinstance(unbind, torch.fx.Node) and unbind.target is aten.unbind.int:
            uargs: Any = unbind.args
            udim = uargs[1] if len(uargs) > 1 else unbind.kwargs.get("dim", 0)
            return uargs[0], udim, args[1], None
    return None


def _fold_select_of_cat(graph: torch.fx.Graph) -> None:
    """Rewrite a select, unbind item or slice of ``cat(xs, d)`` along ``d`` that lies within
    one ``x`` as the same read of that ``x``.

    A dynamics that returns ``torch.stack((theta, theta_dot), -1)`` feeds the next step through
    ``state[..., 0]``: inductor's CPU backend always materialises the ``cat`` (interleaved,
    stride 2), which splits the rollout into one loop per step and stops vectorisation. Reading
    the column straight from its producer leaves one pointwise chain over K. The rewrite is exact
    (the read only moves to the part that holds the data); anything else is left alone.
    """
    aten = torch.ops.aten
    changed = False
    for node in list(graph.nodes):
        found = _cat_read(node) if node.op == "call_function" else None
        if found is None:
            continue
        src, dim, start, stop = found
        if not (isinstance(src, torch.fx.Node) and src.target is aten.cat.default):
            continue
        cat_args: Any = src.args
        inputs = list(cat_args[0])
        cat_dim = cat_args[1] if len(cat_args) > 1 else src.kwargs.get("dim", 0)
        out = src.meta.get("val")
        vals: list[Any] = [
            x.meta.get("val") if isinstance(x, torch.fx.Node) else None for x in inputs
        ]
        if (
            out is None
            or not all(type(v) is int for v in (dim, start, cat_dim))
            or not (stop is None or type(stop) is int)
            or any(v is None or v.dim() != out.dim() for v in vals)
        ):
            continue
        nd = out.dim()
        dim, cat_dim, total = dim % nd, cat_dim % nd, int(out.shape[dim % nd])
        if dim != cat_dim:
            continue
        if stop is None:  # a single index
            start = start % total
        else:  # slice bounds, clipped as aten.slice does
            start, stop = (min(max(b + total if b < 0 else b, 0), total) for b in (start, stop))
            if stop <= start:
                continue
        part, offset = 0, 0
        while start >= offset + int(vals[part].shape[dim]):
            offset += int(vals[part].shape[dim])
            part += 1
        size = int(vals[part].shape[dim])
        if stop is not None and stop > offset + size:
            continue  # the slice spans several parts
        inp, val = inputs[part], vals[part]
        inp_args: Any = inp.args
        if stop is None and inp.target is aten.unsqueeze.default and inp_args[1] % nd == dim:
            node.replace_all_uses_with(inp_args[0])
        elif stop is not None and stop - start == size:
            node.replace_all_uses_with(inp)
        else:
            with graph.inserting_before(node):
                if stop is None:
                    new = graph.call_function(aten.select.int, (inp, dim, start - offset))
                    new.meta["val"] = val.select(dim, start - offset)
                else:
                    new = graph.call_function(
                        aten.slice.Tensor, (inp, dim, start - offset, stop - offset)
                    )
                    new.meta["val"] = val.narrow(dim, start - offset, stop - start)
            node.replace_all_uses_with(new)
        graph.erase_node(node)
        changed = True
    if changed:
        graph.eliminate_dead_code()


def compiled_rollout(
    dynamics: Dynamics,
    running_cost: RunningCost,
    terminal_cost: TerminalCost | None,
    num_samples: int,
    horizon: int,
    action_dim: int,
    device: torch.device,
    dtype: torch.dtype,
) -> Rollout:
    """``(state (n,), actions (K, T, m)) -> state cost (K,)`` as one ``torch.compile`` graph.

    The T steps are unrolled into one graph with the callables inlined, so inductor fuses the
    whole rollout into one vectorised loop over K (on CPU, one C++ kernel) instead of dispatching
    a dozen tiny ops per step. The actions are copied into a reused ``(T, m, K)`` buffer (no
    large allocation, hence no page faults, per call) so that each step's ``(K, m)`` view has
    contiguous columns, which inductor needs to vectorise.

    Each call of this function makes a new code object, hence its own compile cache (many
    controllers never hit dynamo's recompile limit). The first rollout compiles (seconds on CPU,
    about 20 s for the very first compile in a fresh environment; inductor's on-disk cache makes
    repeats faster); later ones with the same shapes reuse it. The callables are captured now:
    reassigning ``controller.dynamics`` afterwards does not reach this path.
    """
    from torch._inductor.custom_graph_pass import CustomGraphPass, get_hash_for_files

    class FoldSelectOfCat(CustomGraphPass):
        def __call__(self, graph: torch.fx.Graph) -> None:
            _fold_select_of_cat(graph)

        def uuid(self) -> Any:
            # Inductor's on-disk cache keys on this: hash this file, so an edit invalidates it.
            try:
                return get_hash_for_files((__file__,), "smppi_gym.fold_select_of_cat")
            except OSError:
                return None  # no source to hash: inductor then skips its cache

    def rollout(x0: torch.Tensor, actions_tmk: torch.Tensor) -> torch.Tensor:
        x = x0.expand(actions_tmk.shape[-1], -1)
        cost: Any = None
        for t in range(horizon):
            a_t = actions_tmk[t].t()
            x = dynamics(x, a_t)
            c = running_cost(x, a_t, t)
            cost = c if cost is None else cost + c
        if terminal_cost is not None:
            cost = cost + terminal_cost(x)
        return cost

    fresh = types.FunctionType(
        rollout.__code__.replace(), rollout.__globals__, "rollout", None, rollout.__closure__
    )
    compiled = torch.compile(
        fresh, dynamic=False, options={"post_grad_custom_pre_pass": FoldSelectOfCat()}
    )

    # A normal (not inference) tensor, so that it can be refilled in and out of inference mode.
    with torch.inference_mode(False):
        buffer = torch.empty(horizon, action_dim, num_samples, device=device, dtype=dtype)

    columns = buffer.view(horizon * action_dim, num_samples)

    def run(state: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        # As the transpose of a (K, T m) matrix, which torch copies in cache-sized tiles: 2.7x
        # faster than the 3-d permute's copy for m = 1 (0.29 against 0.80 ms at K = 10000,
        # T = 40), 1.2x for m = 2.
        columns.copy_(actions.reshape(num_samples, horizon * action_dim).t())
        # clone: the state is then always a tensor of the current mode (one graph per mode).
        return compiled(state.clone(), buffer)

    return run
