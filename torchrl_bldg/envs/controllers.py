"""Classical controllers (DESIGN.md interface) inside the TorchRL env: the adapter.

:func:`controller_obs` turns an env TensorDict into DESIGN.md obs dicts (one per batch
entry); :class:`ControllerPolicy` wraps one controller per entry (or one stateless
controller for all) into a TensorDict policy, e.g.
``env.rollout(288, ControllerPolicy(env, RuleBasedController()))``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tensordict import TensorDictBase

from ..building import constants as C
from ..building.actions import to_normalized
from .layout import OBS_SLICES, OBS_WEEKDAY, split_observation

_WEEKDAY_IN_TIME_FEATURES = OBS_WEEKDAY - OBS_SLICES["time_features"].start

if TYPE_CHECKING:  # pragma: no cover
    from .building_env import BuildingEnv

__all__ = ["controller_obs", "ControllerPolicy"]


def controller_obs(td: TensorDictBase) -> list[dict[str, Any]]:
    """DESIGN.md controller observations, one dict per batch entry of an env TensorDict.

    Reads ``step_of_day``, ``month``, ``day`` and the physical pieces (``T_zone``,
    ``T_out_hist``, ``time_features``; recovered from ``"observation"`` when the env was
    built with ``physical_pieces=False``). Keys: ``step_of_day`` (int), ``hour`` (float,
    interval start), ``weekday`` (bool), ``month``, ``day`` (int), ``T`` (np (5,) °C),
    ``T_out`` (float °C, last completed interval).
    """
    if "T_zone" in td.keys():
        T, T_hist, tf = td.get("T_zone"), td.get("T_out_hist"), td.get("time_features")
    else:
        p = split_observation(td.get("observation"))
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


class ControllerPolicy:
    """TensorDict policy running classical controllers (DESIGN.md interface) in a BuildingEnv.

    Args:
        env: the env (used for batch size, dtype and ``episode_spec`` at step 0).
        controllers: one controller for all entries (it must then be stateless) or a
            sequence of ``B`` controllers, one per batch entry.

    ``policy(td)`` writes ``td["action"]`` (normalized ``(B, 6)``) from the physical
    actions; at ``step_of_day == 0`` it calls ``controller.reset(env.episode_spec(b))``
    where the controller has a ``reset``.
    """

    def __init__(self, env: BuildingEnv, controllers: Callable | Sequence[Callable]) -> None:
        B = env.batch_size[0]
        if isinstance(controllers, Sequence):
            if len(controllers) != B:
                raise ValueError(f"need {B} controllers (one per batch entry), got {len(controllers)}")
            self.controllers = list(controllers)
            self._shared = False
        else:
            self.controllers = [controllers] * B
            self._shared = True
        self.env = env

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        obs = controller_obs(td)
        acts = np.empty((len(obs), C.ACTION_DIM))
        for b, o in enumerate(obs):
            ctrl = self.controllers[b]
            if o["step_of_day"] == 0 and hasattr(ctrl, "reset") and not (self._shared and b > 0):
                ctrl.reset(None if self._shared else self.env.episode_spec(b))
            acts[b] = np.asarray(ctrl(o), dtype=np.float64)
        a = torch.as_tensor(acts, dtype=torch.float64)
        td.set("action", to_normalized(a).to(device=self.env.device, dtype=self.env.dtype))
        return td
