"""The one loop that runs a controller or a policy in :class:`~torchrl_bldg.envs.BuildingEnv`.

Two kinds of *actors* run through the same loop and give traces with identical columns
(:data:`~.kpis.TRACE_COLUMNS`) and the same KPIs (:func:`~.kpis.episode_kpis`):

* :class:`PolicyActor` — a neural policy ``obs (n, env.obs_spec.dim) normalized → action (n, 6)
  normalized`` (e.g. ``module.act`` of a policy loaded with
  ``torchrl_bldg.tracking.load_policy``); all batch entries in one call per step. A policy reads
  the observation of one spec (``policy.obs_spec``): run it in an env built for it
  (:func:`make_eval_env` with ``obs=``; the protocol does, :mod:`.protocol`).
* :class:`ControllerActor` — DESIGN.md classical controllers (``obs dict → (6,)``
  physical action, optional ``reset(spec)``): either one object *shared* by every batch
  entry (it must be stateless across entries, e.g. the rule-based controller) or one
  object *per entry* (stateful, e.g. an MPC). It is the package's one controller
  adapter: this loop, the EnergyPlus plant (:mod:`.energyplus`) and TorchRL (it is also a
  TensorDict policy, ``env.rollout(288, ControllerActor(ctrl))``) run controllers through it.

Reset rule (the same for every caller, :meth:`ControllerActor.reset`): after
``env.reset()``, a per-entry controller gets ``reset(spec_b)`` with its entry's case (day +
DR event) and ``reset_stats()`` when it has one; a shared controller gets ``reset(None)``
once. The specs are read from the env's reset TensorDict (``month``, ``day``,
``dr_start``, ``dr_duration``, ``dr_limit``: :func:`torchrl_bldg.envs.episode_specs`),
never asked of the env. Policies have no reset. Then 288 steps are taken; each step's
decision time is measured around the controller calls (a policy's batched call time is
divided by the batch size).

Use: ``results = rollout(env, actor)`` on an eval-mode env (one :class:`EpisodeResult` per
batch entry), or ``run_cases(actor, cases, env_kwargs)`` which builds the env
(float64 by default, so that classical controllers' physical actions round-trip exactly).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import torch
from tensordict import TensorDictBase

from ..building import constants as C
from ..building.actions import to_normalized
from ..data.dr import EpisodeSpec
from .kpis import ZONES, episode_kpis, make_trace

Controller = Callable[[dict], np.ndarray]
TensorPolicy = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class EpisodeResult:
    """One closed-loop day.

    Attributes:
        spec: the case (day + DR event).
        controller: controller name.
        trace: per-step DataFrame (288 rows, :data:`~.kpis.TRACE_COLUMNS`).
        totals: :func:`~.kpis.episode_kpis` of the trace plus ``ctl_*`` statistics of the
            controller (e.g. MPC solves and fallbacks) when it has ``stats()``.
        plant: ``"rom"`` or ``"energyplus"``.
        raw: on the plant, the co-simulation's own trace of the day (the dataset's columns and
            units: what a re-identification fits on), preceded by the row before it (the day's
            initial state); None on the ROM.
    """

    spec: EpisodeSpec
    controller: str
    trace: pd.DataFrame
    totals: dict[str, Any] = field(default_factory=dict)
    plant: str = "rom"
    raw: pd.DataFrame | None = None


def controller_name(controller: Any) -> str:
    return str(getattr(controller, "name", type(controller).__name__))


@dataclass
class PolicyActor:
    """A neural policy: ``policy(obs) -> action``, both normalized tensors ``(n, 108) → (n, 6)``.

    Args:
        policy: a module with ``act`` (used when present, e.g. ``PolicyMLP.act``) or any callable.
        name: its name in traces and tables (e.g. ``RL-ES``).
        dtype: dtype the observation is cast to (default: the module's parameter dtype, else float32).
    """

    policy: Any
    name: str = "policy"
    dtype: torch.dtype | None = None

    def fn(self) -> TensorPolicy:
        return getattr(self.policy, "act", self.policy)

    def obs_dtype(self) -> torch.dtype:
        if self.dtype is not None:
            return self.dtype
        params = getattr(self.policy, "parameters", None)
        if callable(params):
            for p in params():
                return p.dtype
        return torch.float32

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalized obs ``(n, 108)`` → normalized action ``(n, 6)`` (no grad)."""
        with torch.no_grad():
            a = self.fn()(obs.to(self.obs_dtype()))
        if not isinstance(a, torch.Tensor) or a.shape[-1] != C.ACTION_DIM:
            raise ValueError(
                f"policy {self.name!r} must return a tensor (..., {C.ACTION_DIM}); got {getattr(a, 'shape', type(a))}"
            )
        return a


@dataclass
class ControllerActor:
    """The one adapter that runs classical controllers (DESIGN.md interface) in the env.

    ``controllers``: one object *shared* by every batch entry (it must be stateless across
    entries, e.g. the rule-based controller) or a list with one object *per entry*
    (stateful, e.g. an MPC). The evaluation loop (:func:`rollout`), the EnergyPlus plant
    (:mod:`.energyplus`) and TorchRL (the actor is a TensorDict policy:
    ``env.rollout(288, ControllerActor(ctrl))``) all run controllers through it.

    Reset rule (:meth:`reset`): a per-entry controller gets ``reset_stats()`` (when it has
    one) and ``reset(spec_b)`` with its entry's case; a shared controller gets
    ``reset(None)`` once. The specs come from the env's TensorDict
    (:func:`torchrl_bldg.envs.episode_specs`: ``month``, ``day`` and the DR keys) — a
    controller never asks the env.
    """

    controllers: Controller | Sequence[Controller]
    name: str | None = None

    def per_entry(self, n: int) -> tuple[list[Controller], bool]:
        """``(controllers for the n entries, shared?)``."""
        if isinstance(self.controllers, (list, tuple)):
            if len(self.controllers) != n:
                raise ValueError(f"ControllerActor has {len(self.controllers)} controllers for {n} batch entries")
            ctls = list(self.controllers)
            shared = n > 1 and len({id(c) for c in ctls}) == 1
            return ctls, shared
        return [self.controllers] * n, n > 1

    @property
    def label(self) -> str:
        if self.name:
            return self.name
        c = self.controllers[0] if isinstance(self.controllers, (list, tuple)) else self.controllers
        return controller_name(c)

    def reset(self, specs: Sequence[EpisodeSpec], entries: Sequence[int] | None = None) -> list[Controller]:
        """Start new episodes: apply the reset rule to ``entries`` (default all) of ``len(specs)`` entries.

        Args:
            specs: the case of every batch entry (e.g. ``episode_specs(td)`` of the reset TensorDict).
            entries: the entries whose episodes start (their per-entry controllers are reset).
        Returns:
            the controllers of the entries (for :meth:`decide`).
        """
        ctls, shared = self.per_entry(len(specs))
        if shared:
            if hasattr(ctls[0], "reset"):
                ctls[0].reset(None)
            return ctls
        for b in range(len(specs)) if entries is None else entries:
            c = ctls[b]
            if hasattr(c, "reset_stats"):
                c.reset_stats()
            if hasattr(c, "reset"):
                c.reset(specs[b])
        return ctls

    @staticmethod
    def decide(ctls: Sequence[Controller], obs: Sequence[dict]) -> tuple[np.ndarray, np.ndarray]:
        """``ctls[b](obs[b])`` for every entry: physical actions ``(B, 6)`` and each call's wall time ``(B,)`` [s]."""
        phys = np.empty((len(obs), C.ACTION_DIM))
        dts = np.empty(len(obs))
        for b, o in enumerate(obs):
            t0 = time.perf_counter()
            phys[b] = ctls[b](o)
            dts[b] = time.perf_counter() - t0
        return phys, dts

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        """TensorDict policy: reset the entries at ``step_of_day == 0`` (specs from ``td``),
        then write ``td["action"]`` (normalized, the observation's dtype and device)."""
        from ..envs import controller_obs, episode_specs

        obs = controller_obs(td)
        starts = [b for b, o in enumerate(obs) if o["step_of_day"] == 0]
        if starts:
            ctls = self.reset(episode_specs(td), starts)
        else:
            ctls, _ = self.per_entry(len(obs))
        phys, _ = self.decide(ctls, obs)
        x = td.get("observation")
        td.set("action", controller_action_to_env(phys, x.dtype).to(x.device))
        return td


Actor = PolicyActor | ControllerActor


def actor_name(actor: Actor) -> str:
    return actor.name if isinstance(actor, PolicyActor) else actor.label


def controller_action_to_env(actions: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    """Physical ``(B, 6)`` controller actions → the env's normalized action tensor."""
    a = np.asarray(actions, dtype=np.float64)
    if not np.all(np.isfinite(a)):
        bad = np.nonzero(~np.isfinite(a).all(-1))[0]
        raise ValueError(f"controller returned non-finite actions for batch entries {bad.tolist()}: {a[bad].tolist()}")
    return to_normalized(torch.as_tensor(a, dtype=torch.float64)).to(dtype)


def _f64(x: torch.Tensor) -> np.ndarray:
    return x.detach().to("cpu", torch.float64).numpy()


def _zone_temperatures(td: TensorDictBase, spec) -> torch.Tensor:
    """``T_zone`` of an env TensorDict: its physical piece, else read from the observation of ``spec``."""
    from ..envs import split_observation

    return td.get("T_zone") if "T_zone" in td.keys() else split_observation(td.get("observation"), spec)["T_zone"]


def rollout(env, actor: Actor, specs: Sequence[EpisodeSpec] | None = None) -> list[EpisodeResult]:
    """Run ``actor`` for one day on every batch entry of an eval-mode ``env``.

    Args:
        env: :class:`~torchrl_bldg.envs.BuildingEnv` (``mode="eval"``; its cases are the episodes).
        actor: :class:`PolicyActor` or :class:`ControllerActor`.
        specs: the env's cases as ``EpisodeSpec`` (kept in the results; checked against the
            episodes the env's reset TensorDict describes); default: those episodes
            (:func:`~torchrl_bldg.envs.episode_specs`, where a DR event's ``chi`` is not known).
    Returns:
        one :class:`EpisodeResult` per batch entry, in batch order.
    """
    from ..envs import controller_obs, episode_specs

    B, spec = env.batch_size[0], env.obs_spec  # what a policy observes (a policy must read it: the caller's check)
    td = env.reset()
    running = episode_specs(td)  # what the env runs, read from its TensorDict
    specs = list(running if specs is None else specs)
    if len(specs) != B:
        raise ValueError(f"{len(specs)} specs for an env of batch size {B}")
    for b, (s, e) in enumerate(zip(specs, running)):
        if (
            (e.month, e.day) != (s.month, s.day)
            or (e.dr is None) != (s.dr is None)
            or (s.dr is not None and (e.dr.start, e.dr.duration) != (s.dr.start, s.dr.duration))
        ):
            raise ValueError(f"batch entry {b} of the env runs {e.label}, not {s.label}")
    exo = [env.episode_exogenous(b) for b in range(B)]
    is_policy = isinstance(actor, PolicyActor)
    if is_policy and hasattr(actor.policy, "obs_spec"):  # a policy module reads one observation: this env's?
        from ..modules.policy import check_obs_spec

        check_obs_spec(actor.policy, spec, f"policy {actor.name!r}", "this env")
    ctls: list[Controller] = [] if is_policy else actor.reset(running)
    n = C.STEPS_PER_DAY
    T0 = np.empty((n, B, C.N_ZONES))
    T1 = np.empty((n, B, C.N_ZONES))
    act = np.empty((n, B, C.ACTION_DIM))
    dts = np.empty((n, B))
    keys = ("power", "energy", "discomfort", "dr_violation", "cost", "comfort_low", "comfort_high", "p_bar_now")
    info = {k: np.empty((n, B)) for k in keys}
    reward = np.empty((n, B))
    for t in range(n):
        T_zone = _zone_temperatures(td, spec)
        T0[t] = _f64(T_zone)
        if is_policy:
            t0 = time.perf_counter()
            a = actor(td.get("observation"))
            dts[t] = (time.perf_counter() - t0) / B
            action = a.to(env.dtype)
        else:
            phys, dts[t] = actor.decide(ctls, controller_obs(td))
            action = controller_action_to_env(phys, env.dtype)
        td.set("action", action)
        nxt = env.step(td).get("next")
        T_next = _zone_temperatures(nxt, spec)
        T1[t] = _f64(T_next)
        act[t] = _f64(nxt.get("action_physical"))
        for k in keys:
            info[k][t] = _f64(nxt.get(k)).reshape(B)
        reward[t] = _f64(nxt.get("reward")).reshape(B)
        td = nxt
    steps = np.arange(n)
    out = []
    name = actor_name(actor)
    for b in range(B):
        e = exo[b]
        cols: dict[str, np.ndarray] = {"step": steps, "hour": steps / C.STEPS_PER_HOUR, "T_out": e["T_out"]}
        for i in ZONES:
            cols[f"T_{i}"] = T0[:, b, i - 1]
            cols[f"T_next_{i}"] = T1[:, b, i - 1]
            cols[f"m_dot_{i}"] = act[:, b, i - 1]
        cols["T_da"] = act[:, b, C.N_ZONES]
        for k in keys[:-1]:
            cols[k] = info[k][:, b]
        cols["reward"] = reward[:, b]
        cols["p_bar"] = info["p_bar_now"][:, b]
        cols["weekday"] = np.full(n, bool(e["weekday"]))
        cols["dr"] = e["dr_mask"]
        cols["decision_time"] = dts[:, b]
        trace = make_trace(cols, env.occupied_hours)
        totals = episode_kpis(trace)
        if not is_policy and not (B > 1 and all(c is ctls[0] for c in ctls)) and hasattr(ctls[b], "stats"):
            totals.update({f"ctl_{k}": v for k, v in ctls[b].stats().items() if isinstance(v, (int, float))})
        out.append(EpisodeResult(specs[b], name, trace, totals, "rom"))
    return out


def make_eval_env(cases: Sequence[EpisodeSpec], env_kwargs: dict[str, Any] | None = None):
    """Eval-mode :class:`BuildingEnv` with one entry per case (float64, physical pieces by default)."""
    from ..envs import BuildingEnv

    kw = dict(env_kwargs or {})
    kw.setdefault("dtype", torch.float64)
    kw.setdefault("physical_pieces", True)
    return BuildingEnv(len(cases), mode="eval", cases=list(cases), **kw)


def run_cases(
    actor: Actor, cases: Sequence[EpisodeSpec], env_kwargs: dict[str, Any] | None = None, env=None
) -> list[EpisodeResult]:
    """Run ``actor`` on ``cases`` in one env (``B = len(cases)``; or the given eval ``env``).

    A :class:`ControllerActor` with a list must have one controller per case. (Cases one by
    one, each in its own ``B = 1`` env with a controller built for it by a
    ``factory(env)``: :func:`.parallel.evaluate_parallel`, ``n_workers=1`` in-process.)
    """
    if env is None:
        env = make_eval_env(cases, env_kwargs)
    return rollout(env, actor, list(cases))
