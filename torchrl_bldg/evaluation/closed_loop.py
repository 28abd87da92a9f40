"""Closed-loop evaluation of classical controllers in :class:`~torchrl_bldg.envs.BuildingEnv`.

Any DESIGN.md controller (callable ``obs dict -> (6,)`` physical action, optional
``reset(spec)``) runs through the env in eval mode:

* :func:`run_episode` — one case, ``B = 1`` (stateful controllers such as the MPCs);
* :func:`run_cases` — many cases, one after the other (``B = 1`` each), or batched over
  all cases in one env (``batched=True``; only for stateless controllers such as the
  rule-based one: one controller object serves every entry).

Every step of every episode is recorded in a per-step trace (a pandas DataFrame, one row
per step) built from the env's own step outputs (``td["next"]``: ``discomfort``,
``energy``, ``dr_violation``, ``power``, ``cost``, ``action_physical``, ``reward``, comfort
band, ``p_bar_now``) plus the zone temperatures at the start and end of the step and the
controller's decision time; :func:`episode_kpis` turns a trace into the daily totals and the
SPEC §7 KPIs in physical units.

Actions are handed to the env in its normalized space (``building.actions.to_normalized``);
use ``dtype=torch.float64`` (the default here) so the round trip is exact to ~1e-15.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import torch

from ..building import constants as C
from ..building.actions import to_normalized
from ..data.dataset import BuildingDataset, ExogenousSeries
from ..data.dr import EpisodeSpec, dr_mask_series

Controller = Callable[[dict], np.ndarray]
#: ``factory(env) -> controller``: builds a controller for an env (its ROM and dataset)
ControllerFactory = Callable[[Any], Controller]

ZONES = range(1, C.N_ZONES + 1)
TRACE_COLUMNS: tuple[str, ...] = (
    ("step", "hour", "T_out")
    + tuple(f"T_{i}" for i in ZONES)
    + tuple(f"T_next_{i}" for i in ZONES)
    + tuple(f"m_dot_{i}" for i in ZONES)
    + ("T_da", "power", "energy", "discomfort", "dr_violation", "cost", "reward", "comfort_low", "comfort_high", "p_bar", "dr", "decision_time")
)


@dataclass
class EpisodeResult:
    """One closed-loop day.

    Attributes:
        spec: the case (day + DR event).
        controller: controller name.
        trace: per-step DataFrame (288 rows, :data:`TRACE_COLUMNS`; ``T_i`` at the step's
            start and ``T_next_i`` at its end, ``T_out`` of the step, °C; flows kg/s, power
            kW, energy kWh, violation kW², ``dr`` flag, ``decision_time`` s).
        totals: :func:`episode_kpis` of the trace plus controller statistics (e.g. MPC
            fallbacks) when the controller has ``stats()``.
    """

    spec: EpisodeSpec
    controller: str
    trace: pd.DataFrame
    totals: dict[str, Any] = field(default_factory=dict)


def controller_name(controller: Any) -> str:
    return str(getattr(controller, "name", type(controller).__name__))


def episode_kpis(trace: pd.DataFrame) -> dict[str, float]:
    """Daily totals and SPEC §7 KPIs of a per-step trace.

    Returns:
        ``cost`` (Σ stage cost), ``discomfort`` (Σ ΣD, cost units), ``energy`` [kWh],
        ``dr_violation`` [kW²], ``return`` (Σ reward); ``occupied_discomfort_Kh`` (Σ over
        occupied steps and zones of the distance outside the band × Δt [K·h]),
        ``peak_power`` [kW], ``dr_energy_above_limit_kwh`` (Σ over DR steps of
        max(0, P − P̄) Δt), ``dr_max_exceedance_kw`` (max over DR steps of max(0, P − P̄),
        0 without DR), ``decision_time_mean_s`` / ``_median_s`` / ``_p95_s`` / ``_total_s``.
    """
    Tn = trace[[f"T_next_{i}" for i in ZONES]].to_numpy()
    lo = trace["comfort_low"].to_numpy()[:, None]
    hi = trace["comfort_high"].to_numpy()[:, None]
    dev = np.maximum(Tn - hi, 0.0) + np.maximum(lo - Tn, 0.0)
    occupied = np.isclose(trace["comfort_low"].to_numpy(), C.COMFORT_OCCUPIED[0]) & np.isclose(
        trace["comfort_high"].to_numpy(), C.COMFORT_OCCUPIED[1]
    )
    P = trace["power"].to_numpy()
    exceed = np.maximum(P - trace["p_bar"].to_numpy(), 0.0)
    dr = trace["dr"].to_numpy().astype(bool)
    dtm = trace["decision_time"].to_numpy()
    return {
        "cost": float(trace["cost"].sum()),
        "return": float(trace["reward"].sum()),
        "discomfort": float(trace["discomfort"].sum()),
        "energy": float(trace["energy"].sum()),
        "dr_violation": float(trace["dr_violation"].sum()),
        "occupied_discomfort_Kh": float((dev[occupied].sum()) * C.DT_HOURS),
        "peak_power": float(P.max()) if len(P) else 0.0,
        "dr_energy_above_limit_kwh": float(exceed[dr].sum() * C.DT_HOURS),
        "dr_max_exceedance_kw": float(exceed[dr].max()) if dr.any() else 0.0,
        "decision_time_mean_s": float(dtm.mean()) if len(dtm) else 0.0,
        "decision_time_median_s": float(np.median(dtm)) if len(dtm) else 0.0,
        "decision_time_p95_s": float(np.percentile(dtm, 95)) if len(dtm) else 0.0,
        "decision_time_total_s": float(dtm.sum()),
    }


def _make_env(cases: Sequence[EpisodeSpec], env_kwargs: dict[str, Any] | None):
    from ..envs import BuildingEnv

    kw = dict(env_kwargs or {})
    kw.setdefault("dtype", torch.float64)
    kw.setdefault("physical_pieces", True)
    return BuildingEnv(len(cases), mode="eval", cases=list(cases), **kw)


def _to_env_action(actions: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    a = np.asarray(actions, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"controller returned non-finite actions {a}")
    return to_normalized(torch.as_tensor(a, dtype=torch.float64)).to(dtype)


def _rollout(env, controllers: Sequence[Controller], specs: Sequence[EpisodeSpec]) -> list[pd.DataFrame]:
    """Run ``controllers[b]`` on entry ``b`` of ``env`` (all entries, 288 steps) → traces."""
    from ..envs import controller_obs

    B = env.batch_size[0]
    td = env.reset()
    for b, ctl in enumerate(controllers):
        if hasattr(ctl, "reset") and (b == 0 or ctl is not controllers[b - 1]):
            ctl.reset(specs[b] if len(set(map(id, controllers))) == B else None)
    rows: list[list[dict[str, Any]]] = [[] for _ in range(B)]
    T_out = [env.episode_exogenous(b)["T_out"] for b in range(B)]
    dr_masks = [dr_mask_series(s.dr) for s in specs]
    for t in range(C.STEPS_PER_DAY):
        obs = controller_obs(td)
        acts = np.empty((B, C.ACTION_DIM))
        dts = np.empty(B)
        for b in range(B):
            t0 = time.perf_counter()
            acts[b] = controllers[b](obs[b])
            dts[b] = time.perf_counter() - t0
        td.set("action", _to_env_action(acts, env.dtype))
        td = env.step(td)
        nxt = td.get("next")
        a_phys = nxt.get("action_physical").to(torch.float64).cpu().numpy()
        Tn = nxt.get("T_zone").to(torch.float64).cpu().numpy()
        info = {k: nxt.get(k).to(torch.float64).cpu().numpy().reshape(B) for k in ("power", "energy", "discomfort", "dr_violation", "cost", "comfort_low", "comfort_high", "p_bar_now")}
        reward = nxt.get("reward").to(torch.float64).cpu().numpy().reshape(B)
        for b in range(B):
            r = {"step": t, "hour": t / C.STEPS_PER_HOUR, "T_out": float(T_out[b][t])}
            r.update({f"T_{i}": obs[b]["T"][i - 1] for i in ZONES})
            r.update({f"T_next_{i}": Tn[b, i - 1] for i in ZONES})
            r.update({f"m_dot_{i}": a_phys[b, i - 1] for i in ZONES})
            r["T_da"] = a_phys[b, 5]
            for k in ("power", "energy", "discomfort", "dr_violation", "cost", "comfort_low", "comfort_high"):
                r[k] = info[k][b]
            r["reward"] = reward[b]
            r["p_bar"] = info["p_bar_now"][b]
            r["dr"] = bool(dr_masks[b][t])
            r["decision_time"] = dts[b]
            rows[b].append(r)
        td = nxt
    return [pd.DataFrame(rb, columns=list(TRACE_COLUMNS)) for rb in rows]


def _result(spec: EpisodeSpec, ctl: Any, trace: pd.DataFrame) -> EpisodeResult:
    totals = episode_kpis(trace)
    if hasattr(ctl, "stats"):
        totals.update({f"ctl_{k}": v for k, v in ctl.stats().items() if isinstance(v, (int, float))})
    return EpisodeResult(spec, controller_name(ctl), trace, totals)


def run_episode(controller: Controller, spec: EpisodeSpec, env_kwargs: dict[str, Any] | None = None, env=None) -> EpisodeResult:
    """Run ``controller`` for one day (``spec``) in a ``B = 1`` eval-mode env.

    Args:
        controller: DESIGN.md controller; ``reset(spec)`` is called first when present.
        spec: day + DR event.
        env_kwargs: extra :class:`BuildingEnv` arguments (``dataset``, ``rom``, ``dtype``
            (default float64), ``occupied_hours``...), used when ``env`` is None.
        env: an existing eval env whose single case is ``spec`` (reused, e.g. in workers).
    """
    if env is None:
        env = _make_env([spec], env_kwargs)
    if hasattr(controller, "reset_stats"):
        controller.reset_stats()
    trace = _rollout(env, [controller], [spec])[0]
    return _result(spec, controller, trace)


def run_cases(
    controller: Controller | ControllerFactory,
    cases: Sequence[EpisodeSpec],
    env_kwargs: dict[str, Any] | None = None,
    batched: bool = False,
    is_factory: bool | None = None,
    progress: bool = False,
) -> list[EpisodeResult]:
    """Run one controller (or a ``factory(env) -> controller``) over ``cases``.

    ``batched=True`` runs all cases in one env of ``B = len(cases)`` with the same
    (stateless) controller object for every entry (``reset(None)`` is called once).
    Otherwise each case is its own ``B = 1`` episode; a factory is called once per case
    with that case's env.
    """
    cases = list(cases)
    if is_factory is None:
        is_factory = isinstance(controller, ControllerFactoryWrapper)
    if batched:
        env = _make_env(cases, env_kwargs)
        ctl = controller(env) if is_factory else controller
        traces = _rollout(env, [ctl] * len(cases), cases)
        return [_result(s, ctl, tr) for s, tr in zip(cases, traces)]
    out = []
    it = cases
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(cases, desc="closed loop", unit="day")
    for spec in it:
        env = _make_env([spec], env_kwargs)
        ctl = controller(env) if is_factory else controller
        out.append(run_episode(ctl, spec, env=env))
    return out


# ----------------------------------------------------------------------------- factories
_EXO_CACHE: dict[int, tuple[BuildingDataset, ExogenousSeries]] = {}


def env_exogenous(env) -> ExogenousSeries:
    """The env's exogenous series (baseline trace of its dataset) in float64 — the MPCs'
    perfect forecast. Cached per dataset object."""
    ds = env.dataset
    hit = _EXO_CACHE.get(id(ds))
    if hit is None or hit[0] is not ds:
        if len(_EXO_CACHE) > 8:
            _EXO_CACHE.clear()
        hit = (ds, ExogenousSeries.from_trace(ds.baseline, dtype=torch.float64))
        _EXO_CACHE[id(ds)] = hit
    return hit[1]


class ControllerFactoryWrapper:
    """Picklable ``factory(env) -> controller`` (for :mod:`.parallel`)."""

    def __call__(self, env) -> Controller:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass
class RuleBasedFactory(ControllerFactoryWrapper):
    """Builds the rule-based controller (with the env's occupancy schedule)."""

    kwargs: dict[str, Any] = field(default_factory=dict)

    def __call__(self, env) -> Controller:
        from ..building.rule_based import RuleBasedController

        kw = dict(self.kwargs)
        kw.setdefault("occupied_hours", env.occupied_hours)
        return RuleBasedController(**kw)


@dataclass
class MPCFactory(ControllerFactoryWrapper):
    """Builds an :class:`~torchrl_bldg.control.mpc.MPCController` on the env's ROM with the
    env's exogenous data as perfect forecast. ``kwargs`` go to the controller
    (``horizon``, ``linearized``, ``solver``, ``solver_options``...)."""

    kwargs: dict[str, Any] = field(default_factory=dict)

    def __call__(self, env) -> Controller:
        from ..control.mpc import MPCController

        kw = dict(self.kwargs)
        kw.setdefault("occupied_hours", env.occupied_hours)
        return MPCController(env.rom_params, env_exogenous(env), **kw)


def summarize(results: Sequence[EpisodeResult]) -> pd.DataFrame:
    """One row per episode: controller, case label, has-DR flag and all totals."""
    rows = []
    for r in results:
        rows.append({"controller": r.controller, "case": r.spec.label, "month": r.spec.month, "day": r.spec.day, "has_dr": r.spec.dr is not None, **r.totals})
    return pd.DataFrame(rows)
