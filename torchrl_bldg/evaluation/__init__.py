"""Evaluation (PROBLEM.md §7): the one rollout loop, the protocol, KPIs, closed loop on ROM / EnergyPlus.

* :mod:`.rollout` — :func:`rollout` (policy or controller in the env), :func:`run_cases`,
  :class:`PolicyActor`, :class:`ControllerActor` (the one classical-controller adapter),
  :class:`EpisodeResult`;
* :mod:`.kpis` — the trace format (:data:`TRACE_COLUMNS`), :func:`stage_terms`, :func:`episode_kpis`;
* :mod:`.protocol` — :class:`ControllerSpec`, :func:`standard_controller`, :func:`run_protocol`,
  Table III / KPI tables;
* :mod:`.energyplus` — :func:`run_plant_case` (a test day on the EnergyPlus plant);
* :mod:`.outputs` — the files of an evaluation run; :mod:`.parallel` — process pool / Ray map;
* :mod:`.closed_loop` — one case at a time (``run_episode``) and the controller factories, on the same loop.
"""

from .kpis import ID_COLUMNS, KPI_KEYS, TRACE_COLUMNS, TRACE_UNITS, episode_kpis, kpis_from_traces, stage_terms
from .protocol import (
    ControllerSpec,
    ProtocolResult,
    kpi_table,
    policy_name,
    run_protocol,
    standard_controller,
    table_iii,
)
from .rollout import ControllerActor, EpisodeResult, PolicyActor, make_eval_env, rollout, run_cases

__all__ = [
    "ID_COLUMNS",
    "KPI_KEYS",
    "TRACE_COLUMNS",
    "TRACE_UNITS",
    "ControllerActor",
    "ControllerSpec",
    "EpisodeResult",
    "PolicyActor",
    "ProtocolResult",
    "episode_kpis",
    "kpi_table",
    "kpis_from_traces",
    "make_eval_env",
    "policy_name",
    "rollout",
    "run_cases",
    "run_protocol",
    "stage_terms",
    "standard_controller",
    "table_iii",
]
