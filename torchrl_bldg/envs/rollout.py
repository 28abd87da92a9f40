"""The whole-day rollout behind ``BuildingSim.evaluate_policy`` (and the env's): lean (ES) or differentiable (DPC).

Both modes run the same step (:meth:`~.core.EnvCore.advance`) and the same observation
writer (:meth:`~.core.EnvCore.write_observation`); they differ only in how tensors are held:

* lean: under ``torch.no_grad``, one observation buffer rewritten in place every step,
  episode sums accumulated in place — no TensorDicts and no trajectory in the loop;
* differentiable: grad enabled, a fresh observation tensor every step, sums built out of
  place, optionally detaching the zone-temperature state every ``bptt_truncation`` steps.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDict

from ..building import constants as C
from .core import EnvCore, EpisodeTables, check_action_dtype
from .layout import T_STEPS

__all__ = ["rollout_sums"]


def rollout_sums(
    core: EnvCore,
    policy: Callable[[torch.Tensor], torch.Tensor],
    ep: EpisodeTables,
    *,
    check_finite: bool = True,
    differentiable: bool = False,
    bptt_truncation: int | None = None,
) -> TensorDict:
    """Run ``policy`` (normalized ``(n, core.obs.dim) → (n, 6)``; 108 for the default spec) for 288
    steps on the episodes ``ep``. The zone-history state of a ``zone_history > 1`` observation is
    carried like ``T`` (and detached with it under ``bptt_truncation``).

    The policy must return a floating-point tensor: a bool/integer action is a ``ValueError``
    naming its dtype (never cast), a non-tensor a ``TypeError`` — also with ``check_finite=False``.

    Returns:
        TensorDict(batch ``[n]``): ``"return"`` (Σ reward), ``"cost"``, ``"discomfort"``,
        ``"energy"`` [kWh], ``"dr_violation"`` [kW²] (episode sums) and ``"peak_power"`` [kW].
    """
    if bptt_truncation is not None:
        if not differentiable:
            raise ValueError("bptt_truncation needs differentiable=True")
        if int(bptt_truncation) < 1:
            raise ValueError(f"bptt_truncation must be a positive number of steps, got {bptt_truncation}")
    k = int(bptt_truncation) if bptt_truncation is not None else 0
    with torch.set_grad_enabled(bool(differentiable)):
        n = ep.row0.shape[0]
        dt, dev = core.dtype, core.device
        dim = core.obs.dim
        obs = torch.empty(n, dim, dtype=dt, device=dev)
        T = ep.T_init.clone()
        pending = ep.pending0  # a ROM of L > 1 lags: its history terms (else None)
        lags = ep.T_lags0  # zone_history > 1: the previous zone temperatures (else None)
        acc = torch.zeros(4, n, dtype=dt, device=dev)  # cost, ΣD, E, V
        peak = torch.full((n,), -math.inf, dtype=dt, device=dev)
        for t in range(T_STEPS):
            if differentiable:
                obs = torch.empty(n, dim, dtype=dt, device=dev)  # fresh: the graph keeps the old one
            core.write_observation(obs, T, t, ep, lags)
            a = policy(obs)
            if not isinstance(a, torch.Tensor):
                raise TypeError(
                    f"evaluate_policy: the policy must return a tensor (n, {C.ACTION_DIM}), got {type(a).__name__}"
                )
            check_action_dtype(a, "evaluate_policy: the policy's action")
            a_phys = core.physical_action(a) if check_finite else core.to_physical_clipped(a)
            s = core.advance(T, a_phys, t, ep, pending)
            lags = core.next_lags(lags, T)
            T, pending = s.T_next, s.pending
            if differentiable:
                acc = acc + torch.stack((s.cost, s.discomfort, s.energy, s.dr_violation))
                peak = torch.maximum(peak, s.power)
                if k and (t + 1) % k == 0:
                    T = T.detach()
                    pending = None if pending is None else pending.detach()
                    lags = None if lags is None else lags.detach()
            else:
                acc[0] += s.cost
                acc[1] += s.discomfort
                acc[2] += s.energy
                acc[3] += s.dr_violation
                torch.maximum(peak, s.power, out=peak)
    return TensorDict(
        {
            "return": -acc[0],
            "cost": acc[0],
            "discomfort": acc[1],
            "energy": acc[2],
            "dr_violation": acc[3],
            "peak_power": peak,
        },
        batch_size=[n],
        device=dev,
    )
