"""Closed-loop evaluation of classical controllers in :class:`~torchrl_bldg.envs.BuildingEnv`: one case at a time,
and the controller factories.

Any DESIGN.md controller (callable ``obs dict -> (6,)`` physical action, optional
``reset(spec)``) runs through the env in eval mode:

* :func:`run_episode` — one case, ``B = 1`` (stateful controllers such as the MPCs);
* many cases: :func:`.rollout.run_cases` (all cases in one env: a shared stateless
  controller such as the rule-based one, or one controller per case) or
  :func:`.parallel.evaluate_parallel` (one ``B = 1`` env per case, a controller built for
  each by a picklable ``factory(env)``: :class:`RuleBasedFactory`, :class:`MPCFactory`).

The episodes run through the one loop and the one controller adapter of :mod:`.rollout`
(:func:`.rollout.rollout`, :class:`.rollout.ControllerActor`, shared with neural
policies); every step is recorded in a per-step trace (:data:`.kpis.TRACE_COLUMNS`) built
from the env's own step outputs, and :func:`.kpis.episode_kpis` turns a trace into the
daily totals and the PROBLEM.md §7 KPIs in physical units. :mod:`.protocol` runs the full
evaluation protocol (any mix of controllers and policies, ROM and EnergyPlus plants).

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
    """:func:`.rollout.make_eval_env` (the name the workers and benchmarks use)."""
    return make_eval_env(cases, env_kwargs)


def run_episode(
    controller: Controller, spec: EpisodeSpec, env_kwargs: dict[str, Any] | None = None, env=None
) -> EpisodeResult:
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
    return rollout(env, ControllerActor([controller]), [spec])[0]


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
        rows.append(
            {
                "controller": r.controller,
                "case": r.spec.label,
                "month": r.spec.month,
                "day": r.spec.day,
                "has_dr": r.spec.dr is not None,
                **r.totals,
            }
        )
    return pd.DataFrame(rows)
