"""Closed-loop evaluation of classical controllers in :class:`~torchrl_bldg.envs.BuildingEnv`.

Any DESIGN.md controller (callable ``obs dict -> (6,)`` physical action, optional
``reset(spec)``) runs through the env in eval mode:

* :func:`run_episode` — one case, ``B = 1`` (stateful controllers such as the MPCs);
* :func:`run_cases` — many cases, one after the other (``B = 1`` each), or batched over
  all cases in one env (``batched=True``; only for stateless controllers such as the
  rule-based one: one controller object serves every entry).

The episodes run through the one loop of :mod:`.rollout` (shared with neural policies);
every step is recorded in a per-step trace (:data:`.kpis.TRACE_COLUMNS`) built from the
env's own step outputs, and :func:`.kpis.episode_kpis` turns a trace into the daily totals
and the SPEC §7 KPIs in physical units. :mod:`.protocol` runs the full evaluation protocol
(any mix of controllers and policies, ROM and EnergyPlus plants).

Actions are handed to the env in its normalized space (``building.actions.to_normalized``);
use ``dtype=torch.float64`` (the default here) so the round trip is exact to ~1e-15.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import torch

from ..data.dataset import BuildingDataset, ExogenousSeries
from ..data.dr import EpisodeSpec
from .kpis import TRACE_COLUMNS, episode_kpis  # noqa: F401  (re-exported)
from .rollout import ControllerActor, EpisodeResult, controller_name, make_eval_env, rollout  # noqa: F401

Controller = Callable[[dict], np.ndarray]
#: ``factory(env) -> controller``: builds a controller for an env (its ROM and dataset)
ControllerFactory = Callable[[Any], Controller]


def _make_env(cases: Sequence[EpisodeSpec], env_kwargs: dict[str, Any] | None):
    return make_eval_env(cases, env_kwargs)


def _rollout(env, controllers: Sequence[Controller], specs: Sequence[EpisodeSpec]) -> list[EpisodeResult]:
    """``controllers[b]`` on entry ``b`` of ``env`` through :func:`.rollout.rollout`."""
    return rollout(env, ControllerActor(list(controllers)), specs)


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
    return _rollout(env, [controller], [spec])[0]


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
        return _rollout(env, [ctl] * len(cases), cases)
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
        from ..control import RuleBasedController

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
        MPCController = mpc_controller_class()
        kw = dict(self.kwargs)
        kw.setdefault("occupied_hours", env.occupied_hours)
        return MPCController(env.rom_params, env_exogenous(env), **kw)


def mpc_controller_class():
    """``MPCController`` from :mod:`torchrl_bldg.control` (or its ``mpc`` module)."""
    try:
        from ..control import MPCController
    except ImportError:
        from ..control.mpc import MPCController
    return MPCController


def summarize(results: Sequence[EpisodeResult]) -> pd.DataFrame:
    """One row per episode: controller, case label, has-DR flag and all totals."""
    rows = []
    for r in results:
        rows.append({"controller": r.controller, "case": r.spec.label, "month": r.spec.month, "day": r.spec.day, "has_dr": r.spec.dr is not None, **r.totals})
    return pd.DataFrame(rows)
