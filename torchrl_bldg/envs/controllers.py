"""What a classical controller (DESIGN.md interface) reads from an env TensorDict.

* :func:`controller_obs` — the DESIGN.md obs dicts (one per batch entry);
* :func:`episode_specs` — the :class:`~torchrl_bldg.data.dr.EpisodeSpec` of every entry's
  episode (day + DR event), from the TensorDict's ``month``, ``day`` and DR keys
  (:data:`~.layout.DR_KEYS`) — what ``controller.reset(spec)`` gets.

Both read only the TensorDict (never the env object). The one adapter that runs
controllers on these is :class:`torchrl_bldg.evaluation.rollout.ControllerActor`.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase

from ..building import constants as C
from ..data.dr import DREvent, EpisodeSpec
from .layout import DR_KEYS, OBS_DIM, OBS_SLICES, OBS_WEEKDAY, split_observation

_WEEKDAY_IN_TIME_FEATURES = OBS_WEEKDAY - OBS_SLICES["time_features"].start

__all__ = ["controller_obs", "episode_specs"]


def controller_obs(td: TensorDictBase) -> list[dict[str, Any]]:
    """DESIGN.md controller observations, one dict per batch entry of an env TensorDict.

    Reads ``step_of_day``, ``month``, ``day`` and the physical pieces (``T_zone``,
    ``T_out_hist``, ``time_features``; recovered from ``"observation"`` when the env was
    built with ``physical_pieces=False``: its first ``OBS_DIM`` entries, the paper's pieces, under
    any observation spec). Keys: ``step_of_day`` (int), ``hour`` (float,
    interval start), ``weekday`` (bool), ``month``, ``day`` (int), ``T`` (np (5,) °C),
    ``T_out`` (float °C, last completed interval).
    """
    if "T_zone" in td.keys():
        T, T_hist, tf = td.get("T_zone"), td.get("T_out_hist"), td.get("time_features")
    else:  # the paper's pieces are the first OBS_DIM entries of every spec's vector (layout.py)
        p = split_observation(td.get("observation")[..., :OBS_DIM])
        T, T_hist, tf = p["T_zone"], p["T_out_hist"], p["time_features"]
    T = T.detach().to("cpu", torch.float64).numpy().reshape(-1, C.N_ZONES)
    T_last = T_hist[..., -1].detach().to("cpu", torch.float64).numpy().reshape(-1)
    wd = (tf[..., _WEEKDAY_IN_TIME_FEATURES] > 0.5).cpu().numpy().reshape(-1)
    step = td.get("step_of_day").cpu().numpy().reshape(-1)
    month = td.get("month").cpu().numpy().reshape(-1)
    day = td.get("day").cpu().numpy().reshape(-1)
    return [
        {
            "step_of_day": int(step[b]),
            "hour": float(step[b]) / C.STEPS_PER_HOUR,
            "weekday": bool(wd[b]),
            "month": int(month[b]),
            "day": int(day[b]),
            "T": T[b].copy(),
            "T_out": float(T_last[b]),
        }
        for b in range(T.shape[0])
    ]


def episode_specs(td: TensorDictBase) -> list[EpisodeSpec]:
    """The episode of every batch entry of an env TensorDict as ``EpisodeSpec`` (day + DR event).

    Reads ``month``, ``day``, ``dr_start``, ``dr_duration`` (steps, 0 = no event) and
    ``dr_limit`` [kW] (the env writes them after every reset and step). The event's ``chi``
    is not known (NaN); its limit is the env's (in the env's dtype).
    """
    missing = [k for k in ("month", "day", *DR_KEYS) if k not in td.keys()]
    if missing:
        raise KeyError(
            f"episode_specs: the TensorDict lacks {missing} (an env TensorDict has month, day and {list(DR_KEYS)})"
        )
    month = td.get("month").cpu().reshape(-1).tolist()
    day = td.get("day").cpu().reshape(-1).tolist()
    start = td.get("dr_start").cpu().reshape(-1).tolist()
    dur = td.get("dr_duration").cpu().reshape(-1).tolist()
    limit = td.get("dr_limit").detach().to("cpu", torch.float64).reshape(-1).tolist()
    return [
        EpisodeSpec(int(m), int(d), DREvent(int(s), int(n), float(p)) if n > 0 else None)
        for m, d, s, n, p in zip(month, day, start, dur, limit)
    ]
