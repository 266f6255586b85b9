"""Validation for :class:`~torchrl_falcon.modules.FusionART`: its settings and its inputs.

Every check raises a ``ValueError`` that names the parameter, the value it got and what is valid.
"""
from __future__ import annotations

from collections.abc import Sequence
from types import SimpleNamespace

import torch

#: per-channel inputs of :class:`~torchrl_falcon.modules.FusionART` (None: presented as all ones).
Inputs = Sequence["torch.Tensor | None"]

#: the template learning rules of :class:`~torchrl_falcon.modules.FusionART` (``learning_rule``).
LEARNING_RULES = ("fuzzy_and", "replace")


def per_channel(name: str, value, n: int, low: float, high: float, open_low: bool = False) -> tuple[float, ...]:
    """``value`` (a scalar or one per channel) as ``n`` floats in ``[low, high]`` (``(low, high]``
    with ``open_low``).

    >>> per_channel("rho", 0.5, 3, 0.0, 1.0)
    (0.5, 0.5, 0.5)
    """
    values = tuple(float(v) for v in value) if isinstance(value, (list, tuple)) else (float(value),) * n
    if len(values) != n:
        raise ValueError(f"{name}={value!r} has {len(values)} values; expected one per channel ({n})")
    for v in values:
        if v != v or v > high or (v <= low if open_low else v < low):
            rng = f"({low}, {high}]" if open_low else f"[{low}, {high}]"
            raise ValueError(f"{name}={value!r} holds {v}; every value must lie in {rng}")
    return values


def flag(name: str, value) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{name}={value!r} must be a bool")
    return value


def count(name: str, value, low: int, allow_none: bool = False) -> int | None:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name}={value!r} must be {'None or ' if allow_none else ''}an int >= {low}")
    return value


def parts(value, dim: int, name: str = "part_vigilance") -> tuple[tuple[tuple[int, ...], float], ...]:
    """``part_vigilance`` (or ``readout_prefer``) as ``((dims, ρ_p), ...)``, checked against the
    state channel's ``dim``."""
    if not isinstance(value, (list, tuple)):
        raise ValueError(f"{name}={value!r} must be a sequence of (dims, rho) pairs")
    out = []
    for part in value:
        ok = isinstance(part, (list, tuple)) and len(part) == 2 and isinstance(part[0], (list, tuple, range))
        dims = tuple(part[0]) if ok else ()
        ok = ok and len(dims) > 0 and len(set(dims)) == len(dims) and all(
            isinstance(d, int) and not isinstance(d, bool) and 0 <= d < dim for d in dims)
        rho = part[1] if ok else None
        if not ok or isinstance(rho, bool) or not isinstance(rho, (int, float)) or not 0.0 <= rho <= 1.0:
            raise ValueError(f"{name} holds {part!r}; each part must be (dims, rho) with distinct state dims "
                             f"in [0, {dim}) and rho in [0, 1]")
        out.append((dims, float(rho)))
    return tuple(out)


def keep(value, num_parts: int) -> tuple[tuple[int, ...], ...]:
    """``readout_fallback_keep`` as a tuple of index tuples, each index one of the ``num_parts`` parts."""
    if not isinstance(value, (tuple, list)) or any(
            not isinstance(k, (tuple, list)) or any(isinstance(i, bool) or not isinstance(i, int)
                                                    or not 0 <= i < num_parts for i in k) for k in value):
        raise ValueError(f"readout_fallback_keep={value!r} must be one sequence per action of indices into "
                         f"part_vigilance (0 to {num_parts - 1})")
    return tuple(tuple(int(i) for i in k) for k in value)


def rules(value: str | Sequence[str], n: int) -> tuple[str, ...]:
    out = (value,) * n if isinstance(value, str) else tuple(value)
    if len(out) != n or any(r not in LEARNING_RULES for r in out):
        raise ValueError(f"learning_rule={value!r} must be one of {LEARNING_RULES} or a sequence of "
                         f"{n} of them (one per channel)")
    return out


def channels(value, n: int, state_channel: int) -> tuple[int, ...]:
    """``overwrite_channels`` as sorted, distinct channel indices (None: the state channel)."""
    if value is None:
        value = (state_channel,)
    oc = tuple(value) if isinstance(value, (tuple, list)) else None
    if (not oc or len(set(oc)) != len(oc)
            or any(isinstance(c, bool) or not isinstance(c, int) or not -n <= c < n for c in oc)):
        raise ValueError(f"overwrite_channels={value!r} must be None or a non-empty sequence of "
                         f"distinct channel indices in [{-n}, {n})")
    return tuple(sorted(c % n for c in oc))


def networks(value, G: int, device: torch.device) -> torch.Tensor | None:
    """``networks`` as a long tensor of ascending, distinct network indices in ``[0, G)``, or None."""
    if value is None:
        return None
    if not isinstance(value, torch.Tensor) or value.ndim != 1 or value.dtype not in (torch.int32, torch.int64):
        raise ValueError(f"networks must be None or a 1-D integer tensor of network indices; got "
                         f"{getattr(value, 'dtype', type(value))} {tuple(getattr(value, 'shape', ()))}")
    if value.numel() and bool((value[0] < 0) | (value[-1] >= G) | (value[1:] <= value[:-1]).any()):
        raise ValueError(f"networks={value.tolist()} must hold ascending, distinct indices in [0, {G}) "
                         f"(e.g. mask.nonzero()[:, 0])")
    return value.to(device, torch.long)


def inputs(value, dims: tuple[int, ...], G: int, allow_none: bool, dtype: torch.dtype, name: str = "inputs",
           subset: bool = False) -> list:
    """Per-channel inputs ``[G, D_k]`` or ``[G, M, D_k]`` with values in ``[0, 1]``, in ``dtype``."""
    if not isinstance(value, (list, tuple)) or len(value) != len(dims):
        got = len(value) if isinstance(value, (list, tuple)) else type(value).__name__
        raise ValueError(f"{name} must be a list of {len(dims)} per-channel tensors; got {got}")
    lead, which = None, "len(networks)" if subset else "G"
    for k, x in enumerate(value):
        if x is None:
            if not allow_none:
                raise ValueError(f"{name}[{k}] is None; learning needs every channel")
            continue
        if not isinstance(x, torch.Tensor) or not x.is_floating_point():
            raise ValueError(f"{name}[{k}] must be a floating tensor; got {getattr(x, 'dtype', type(x))}")
        if x.ndim not in (2, 3) or x.shape[0] != G or x.shape[-1] != dims[k]:
            raise ValueError(f"{name}[{k}] has shape {tuple(x.shape)}; expected [{which}={G}, D={dims[k]}] "
                             f"or [{which}, M, D]")
        if lead is None:
            lead = tuple(x.shape[:-1])
        elif tuple(x.shape[:-1]) != lead:
            raise ValueError(f"{name}[{k}] has leading shape {tuple(x.shape[:-1])}; other channels have {lead}")
        if not bool(((x >= 0) & (x <= 1)).all()):  # NaN fails both comparisons
            raise ValueError(f"{name}[{k}] holds values outside [0, 1] or NaN; inputs must lie in [0, 1]")
    if lead is None:
        raise ValueError(f"{name} has no channel with data")
    if not allow_none and len(lead) != 1:
        raise ValueError(f"learn takes one input per network, shape [G, D]; got leading shape {lead}")
    return [None if x is None else x.to(dtype) for x in value]


def mask(value, G: int, device: torch.device, subset: bool) -> torch.Tensor:
    """``learn``'s ``mask``: None (every network) or a bool tensor ``[G]``."""
    if value is None:
        return torch.ones(G, dtype=torch.bool, device=device)
    if not isinstance(value, torch.Tensor) or value.dtype != torch.bool or value.shape != (G,):
        which = "len(networks)" if subset else "G"
        raise ValueError(f"mask must be a bool tensor of shape [{which}={G}]; got "
                         f"{getattr(value, 'dtype', type(value))} {tuple(getattr(value, 'shape', ()))}")
    return value.to(device)


def full(max_nodes: int) -> RuntimeError:
    """The error of a learn that needs a node past ``max_nodes`` under ``on_full="error"``."""
    return RuntimeError(f"a network reached max_nodes={max_nodes} committed nodes and needs another; "
                        f"raise max_nodes or use on_full='skip'")


def settings(channel_dims, alpha, beta, gamma, rho, num_networks, initial_capacity, max_nodes, on_full,
             match_tracking, match_tracking_step, overwrite_on_state_match, overwrite_channels, uncommitted_value,
             learning_rule, value_readout, readout_vigilance, part_vigilance, readout_action_vigilance,
             readout_prefer, readout_part_fallback, readout_fallback_keep, state_channel, dtype) -> dict:
    """:class:`~torchrl_falcon.modules.FusionART`'s settings, checked and normalized, by attribute name."""
    out = SimpleNamespace()
    dims = tuple(channel_dims)
    if not dims or any(isinstance(d, bool) or not isinstance(d, int) or d < 1 for d in dims):
        raise ValueError(f"channel_dims={channel_dims!r} must be a non-empty sequence of ints >= 1")
    C = out.num_channels = len(dims)
    out.channel_dims = dims
    out.alpha = per_channel("alpha", alpha, C, 0.0, float("inf"), open_low=True)
    out.beta = per_channel("beta", beta, C, 0.0, 1.0)
    out.gamma = per_channel("gamma", gamma, C, 0.0, 1.0)
    if abs(sum(out.gamma) - 1.0) > 1e-6:
        raise ValueError(f"gamma={gamma!r} sums to {sum(out.gamma)}; the contributions must sum to 1")
    out.rho = per_channel("rho", rho, C, 0.0, 1.0)
    out.num_networks = count("num_networks", num_networks, 1)
    count("initial_capacity", initial_capacity, 2)
    out.max_nodes = count("max_nodes", max_nodes, 1, allow_none=True)
    if on_full not in ("error", "skip"):
        raise ValueError(f"on_full={on_full!r} is not valid; expected 'error' or 'skip'")
    if not 0.0 <= float(match_tracking_step) <= 1.0:
        raise ValueError(f"match_tracking_step={match_tracking_step!r} must lie in [0, 1]")
    if uncommitted_value is not None and not 0.0 <= float(uncommitted_value) <= 1.0:
        raise ValueError(f"uncommitted_value={uncommitted_value!r} must be None or lie in [0, 1]")
    if value_readout not in ("first", "center"):
        raise ValueError(f"value_readout={value_readout!r} is not valid; expected 'first' or 'center'")
    if not -C <= state_channel < C:
        raise ValueError(f"state_channel={state_channel} must index one of the {C} channels")
    if not dtype.is_floating_point:
        raise ValueError(f"dtype={dtype} must be a floating dtype")
    out.on_full, out.value_readout, out.state_channel = on_full, value_readout, state_channel % C
    out.learning_rule = rules(learning_rule, C)
    out.match_tracking = flag("match_tracking", match_tracking)
    out.match_tracking_step = float(match_tracking_step)
    out.overwrite_on_state_match = flag("overwrite_on_state_match", overwrite_on_state_match)
    out.overwrite_channels = channels(overwrite_channels, C, out.state_channel)
    out.uncommitted_value = None if uncommitted_value is None else float(uncommitted_value)
    out.readout_vigilance = flag("readout_vigilance", readout_vigilance)
    out.readout_action_vigilance = flag("readout_action_vigilance", readout_action_vigilance)
    out.part_vigilance = parts(part_vigilance, dims[out.state_channel])
    out.readout_prefer = parts(readout_prefer, dims[out.state_channel], "readout_prefer")
    out.readout_part_fallback = flag("readout_part_fallback", readout_part_fallback)
    if readout_part_fallback and not out.part_vigilance:
        raise ValueError("readout_part_fallback=True needs part_vigilance: it changes what the readout does "
                         "where no node passes the parts, and there are none")
    out.readout_fallback_keep = keep(readout_fallback_keep, len(out.part_vigilance))
    if out.readout_fallback_keep and not readout_part_fallback:
        raise ValueError("readout_fallback_keep needs readout_part_fallback=True: it names the parts the "
                         "fallback still tests")
    return vars(out)


def part_layout(every, device) -> tuple[torch.Tensor, list[tuple[int, int]]]:
    """Every part's dims laid end to end (a dim in two parts appears in both), and each part's slice."""
    ends = [0]
    for d, _ in every:
        ends.append(ends[-1] + len(d))
    return (torch.tensor([i for d, _ in every for i in d], dtype=torch.long, device=device),
            list(zip(ends[:-1], ends[1:])))
