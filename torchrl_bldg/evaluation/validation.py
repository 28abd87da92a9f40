"""The validation protocol every learner logs its learning curve with (PROBLEM.md §4, paper Fig. 2).

:class:`Validation` holds fixed cases and scores any policy on them:

* building (:class:`~torchrl_bldg.envs.BuildingSim` or :class:`~torchrl_bldg.envs.BuildingEnv`):
  each of ``days`` (training days) once without DR and once with one DR event drawn from
  ``dr_seed`` (:func:`torchrl_bldg.data.dr.evaluation_cases`) — the same cases for ES, PPO
  and DPC, so their curves join;
* toy tasks (e.g. :class:`torchrl_bldg.es.tasks.TrackingTask`): ``n_cases`` initial states
  from ``dr_seed``.

``evaluate(act)`` takes ANY observation → action callable (normalized ``Tensor (n, 108) →
Tensor (n, 6)``), or a module with a deterministic ``act`` method (a loaded policy of any
stage), and runs it through the env's lean ``evaluate_policy``; it returns mean episode
metrics overall, on DR cases (``_dr``) and on non-DR cases (``_nodr``): ``cost``,
``discomfort`` [K·h], ``energy`` [kWh], ``dr_violation`` [kW²], ``peak_power`` [kW].
``rule_based()`` scores the rule-based controller (PROBLEM.md §6) on the same cases. A task with a
ROM ensemble (trained for the spread) is validated on the nominal ROM as always — ``cost`` etc. —
and on every member with the same cases: their mean as ``ensemble_cost``, ``ensemble_cost_dr`` …

Usage::

    val = Validation.from_config({"days": [[7, 2], [7, 7]], "dr_seed": 7}, env)
    m = val.evaluate(policy.act)     # {"cost": …, "cost_dr": …, "cost_nodr": …, …}
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

METRIC_KEYS = ("cost", "discomfort", "energy", "dr_violation", "peak_power")


class Validation:
    """Fixed validation cases and the metrics of a policy on them.

    Args:
        task: a ``BuildingSim`` or ``BuildingEnv`` (any batch size; its dataset and ROM
            are used) or a toy task with ``sample_cases`` / ``evaluate_policy``.
        days: building only: ``[(month, day), …]`` training days.
        dr_seed: seed of the DR events (building) or of the initial states (toy task).
        n_cases: toy task only: number of fixed cases.
    """

    def __init__(
        self, task: Any, days: Sequence[Sequence[int]] | None = None, dr_seed: int = 7, n_cases: int = 16
    ) -> None:
        from ..envs import BuildingEnv, BuildingSim

        self.task = task
        self.dr_seed = int(dr_seed)
        self.episode_steps = int(getattr(task, "episode_steps", 288))
        if isinstance(task, (BuildingEnv, BuildingSim)):
            from ..data.dr import evaluation_cases

            if not days:
                raise ValueError("validation.days: the building validation needs at least one (month, day)")
            self.days = [tuple(int(x) for x in d) for d in days]
            self.specs = evaluation_cases(days=self.days, seed=self.dr_seed)
            self.cases = task.cases_to_td(self.specs)
            self.is_dr = torch.tensor([s.dr is not None for s in self.specs])
            self.kind = "building"
            # an ensemble-trained task: the same cases on every member too (their mean is logged beside)
            M = len(getattr(task, "rom_ensemble", ()) or ())
            if M:
                self.ensemble_cases = torch.cat([task.cases_to_td(self.specs, rom_member=k) for k in range(M)])
        else:
            self.days = None
            self.specs = None
            self.cases = task.sample_cases(int(n_cases), torch.Generator().manual_seed(self.dr_seed))
            self.is_dr = torch.zeros(int(n_cases), dtype=torch.bool)
            self.kind = type(task).__name__

    @classmethod
    def from_config(cls, vcfg: Mapping[str, Any], task: Any) -> "Validation":
        """From a recipe's ``validation`` config section (``days``, ``dr_seed``, ``n_cases``)."""
        return cls(
            task, days=vcfg.get("days"), dr_seed=int(vcfg.get("dr_seed", 7)), n_cases=int(vcfg.get("n_cases", 16))
        )

    ensemble_cases: TensorDictBase | None = None

    @property
    def n_cases(self) -> int:
        return int(self.cases.batch_size[0])

    @property
    def env_steps(self) -> int:
        """Env steps one validation costs (cases × episode length, ensemble members included)."""
        extra = 0 if self.ensemble_cases is None else int(self.ensemble_cases.batch_size[0])
        return (self.n_cases + extra) * self.episode_steps

    def protocol_id(self) -> str:
        """Short stable id of the cases (registry tag ``val_protocol``: costs compare only within one)."""
        key = {
            "kind": self.kind,
            "days": self.days,
            "dr_seed": self.dr_seed,
            "n": self.n_cases,
            "steps": self.episode_steps,
        }
        return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]

    def metrics(self, out: TensorDictBase) -> dict[str, float]:
        """Episode sums (batch ``[n_cases]``, or a whole number of copies of the cases) → mean
        metrics overall, on DR and on non-DR cases."""
        m: dict[str, float] = {}
        is_dr = self.is_dr.repeat(int(out.batch_size[0]) // self.n_cases)
        for k in (k for k in METRIC_KEYS if k in out.keys()):
            v = out.get(k).double()
            m[k] = float(v.mean())
            if is_dr.any():
                m[f"{k}_dr"] = float(v[is_dr].mean())
            if (~is_dr).any():
                m[f"{k}_nodr"] = float(v[~is_dr].mean())
        return m

    @torch.no_grad()
    def evaluate(self, act: Callable[[torch.Tensor], torch.Tensor] | Any) -> dict[str, float]:
        """Metrics of a deterministic policy: ``act(obs (n, obs_spec.dim)) → action (n, 6)`` in [-1, 1],
        or a module with such an ``act`` method (used in preference to its ``forward``)."""
        fn = getattr(act, "act", act)
        if not callable(fn):
            raise TypeError(f"Validation.evaluate needs an observation → action callable, got {type(act).__name__}")
        if hasattr(act, "obs_spec") and getattr(self.task, "obs_spec", None) is not None:
            from ..modules.policy import check_obs_spec

            check_obs_spec(act, self.task.obs_spec, "the validated policy", "the validation env")
        m = self.metrics(self.task.evaluate_policy(fn, self.cases))
        if self.ensemble_cases is not None:  # the mean over the ensemble's members on the same cases
            m |= {
                f"ensemble_{k}": v for k, v in self.metrics(self.task.evaluate_policy(fn, self.ensemble_cases)).items()
            }
        return m

    def _rule_based_results(self):
        from ..control.rule_based import RuleBasedController
        from ..envs import BuildingEnv
        from .rollout import ControllerActor, rollout

        env = BuildingEnv(
            len(self.specs), mode="eval", cases=self.specs, dataset=self.task.dataset, rom=self.task.rom_params
        )
        return rollout(env, ControllerActor(RuleBasedController()), self.specs)

    def rule_based_mean_action(self) -> torch.Tensor:
        """``(6,)`` normalized action of the rule-based controller averaged over every step of these
        cases (the operating point ``policy.init_action=rule-based`` starts a policy at; building only)."""
        if self.specs is None:
            raise ValueError("policy.init_action=rule-based needs the building task (the rule-based controller)")
        from ..building.actions import to_normalized
        from ..building.constants import N_ZONES

        cols = [f"m_dot_{i}" for i in range(1, N_ZONES + 1)] + ["T_da"]
        acts = torch.cat([torch.tensor(r.trace[cols].to_numpy()) for r in self._rule_based_results()])
        return to_normalized(acts).mean(0).to(torch.float32)

    def rule_based(self) -> dict[str, float] | None:
        """Rule-based controller (PROBLEM.md §6) on the same cases, through the one controller/policy
        loop of the evaluation (:func:`torchrl_bldg.evaluation.rollout.rollout`; building only)."""
        if self.specs is None:
            return None
        results = self._rule_based_results()
        sums = {k: torch.tensor([float(r.totals[k]) for r in results], dtype=torch.float64) for k in METRIC_KEYS}
        return self.metrics(TensorDict(sums, batch_size=[len(self.specs)]))
