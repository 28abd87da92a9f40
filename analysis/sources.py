"""Readers of the evaluation run folder and of the MLflow training runs (figures and report).

An evaluation folder (``recipes/evaluate.py``) holds ``table_iii.csv``, ``kpis.csv``,
``episodes.csv``, ``traces.csv.gz``, ``cases.json``, ``controllers.json`` and ``results.json``
(:mod:`torchrl_bldg.evaluation.outputs`). Training runs are found in MLflow by experiment name
(``bldg-two-stage``, ``bldg-es``, ``bldg-ppo``, ``bldg-dpc``), tags (``stage``, ``init``,
``mlflow.parentRunId``) and params (``init_policy``, ``ppo.num_envs``, ``es.lr``), or given by
run id.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

#: controllers in the order the paper reports them (others follow alphabetically)
CONTROLLER_ORDER = ("RL-PPO", "RL-ES", "RL-DPC", "ES→DPC", "MPC-ROM", "MPC-LIN", "oracle", "rule-based")
PLANTS = ("rom", "energyplus")
PLANT_LABEL = {"rom": "ROM", "energyplus": "EnergyPlus"}
REQUIRED_FILES = ("table_iii.csv", "kpis.csv", "traces.csv.gz", "results.json", "cases.json")


def order_controllers(names) -> list[str]:
    names = list(dict.fromkeys(names))
    known = [c for c in CONTROLLER_ORDER if c in names]
    return known + sorted(c for c in names if c not in CONTROLLER_ORDER)


@dataclass
class EvalRun:
    """The files of one evaluation run folder (checked on load)."""

    folder: Path
    table_iii: pd.DataFrame
    kpis: pd.DataFrame
    results: dict[str, Any]
    cases: list[dict[str, Any]]
    controllers: dict[str, Any] = field(default_factory=dict)
    _traces: pd.DataFrame | None = None

    @classmethod
    def load(cls, folder: str | Path) -> "EvalRun":
        folder = Path(folder)
        if not folder.is_dir():
            raise FileNotFoundError(
                f"--eval {folder}: not a folder (run `python recipes/evaluate.py` first; it prints run_dir)"
            )
        missing = [f for f in REQUIRED_FILES if not (folder / f).is_file()]
        if missing:
            raise FileNotFoundError(
                f"{folder}: not an evaluation run folder, missing "
                f"{missing} (layout: torchrl_bldg/evaluation/outputs.py)"
            )
        t3 = pd.read_csv(folder / "table_iii.csv")
        need = {"plant", "controller", "non_dr", "dr"}
        if not need <= set(t3.columns):
            raise ValueError(
                f"{folder / 'table_iii.csv'}: columns {list(t3.columns)} lack {sorted(need - set(t3.columns))}"
            )
        try:
            results = json.loads((folder / "results.json").read_text())
            cases = json.loads((folder / "cases.json").read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{folder}: unreadable JSON ({e})") from e
        ctl_path = folder / "controllers.json"
        controllers = json.loads(ctl_path.read_text()) if ctl_path.is_file() else {}
        return cls(folder, t3, pd.read_csv(folder / "kpis.csv"), results, cases, controllers)

    @property
    def traces(self) -> pd.DataFrame:
        if self._traces is None:
            from torchrl_bldg.evaluation.outputs import read_traces

            self._traces = read_traces(self.folder)
        return self._traces

    @property
    def plants(self) -> list[str]:
        present = set(self.table_iii["plant"])
        return [p for p in PLANTS if p in present] + sorted(present - set(PLANTS))

    def controller_names(self, plant: str | None = None) -> list[str]:
        t = self.table_iii if plant is None else self.table_iii[self.table_iii["plant"] == plant]
        return order_controllers(t["controller"])

    @property
    def eval_run_id(self) -> str | None:
        """The MLflow evaluation run id (``", "``-joined for a merged folder, :mod:`analysis.merge_eval`)."""
        rid = (self.results.get("runs") or {}).get("evaluate")
        return ", ".join(map(str, rid)) if isinstance(rid, list) else rid


def daily_costs(traces: pd.DataFrame) -> pd.DataFrame:
    """Daily cost per ``plant, controller, case`` recomputed from the traces (Σ stage cost)."""
    cols = ["plant", "controller", "case", "month", "day", "has_dr"]
    return traces.groupby(cols, as_index=False, sort=False)["cost"].sum()


def table_from_traces(traces: pd.DataFrame) -> dict[str, dict[str, dict[str, float]]]:
    """``{plant: {controller: {"non_dr": mean daily cost, "dr": …}}}`` from the traces."""
    d = daily_costs(traces)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for (plant, ctl), g in d.groupby(["plant", "controller"], sort=False):
        nd, dr = g[g["has_dr"] == 0]["cost"], g[g["has_dr"] == 1]["cost"]
        out.setdefault(plant, {})[ctl] = {
            "non_dr": float(nd.mean()) if len(nd) else float("nan"),
            "dr": float(dr.mean()) if len(dr) else float("nan"),
        }
    return out


# ============================================================================ MLflow
class Runs:
    """MLflow look-ups of the training runs (read-only)."""

    def __init__(self, tracking_uri: str | None = None):
        from mlflow.tracking import MlflowClient

        from torchrl_bldg.tracking import resolve_tracking_uri

        self.uri = resolve_tracking_uri(tracking_uri)
        self.client = MlflowClient(tracking_uri=self.uri)

    def experiment_runs(self, name: str, filter_string: str = "") -> list:
        exp = self.client.get_experiment_by_name(name)
        if exp is None:
            return []
        return list(
            self.client.search_runs(
                [exp.experiment_id],
                filter_string=filter_string,
                order_by=["attributes.start_time DESC"],
                max_results=500,
            )
        )

    def get(self, run_id: str):
        return self.client.get_run(run_id)

    def children(self, parent_id: str) -> list:
        """Runs (any experiment) tagged ``mlflow.parentRunId = parent_id``."""
        exps = [e.experiment_id for e in self.client.search_experiments()]
        return list(
            self.client.search_runs(exps, filter_string=f"tags.`mlflow.parentRunId` = '{parent_id}'", max_results=100)
        )

    def history(self, run_id: str, key: str) -> pd.DataFrame:
        """``step, value`` of a metric, sorted by step (empty when never logged)."""
        h = self.client.get_metric_history(run_id, key)
        df = pd.DataFrame({"step": [m.step for m in h], "value": [m.value for m in h]})
        return df.sort_values("step").drop_duplicates("step", keep="last").reset_index(drop=True)

    # --------------------------------------------------------------- the runs of each figure
    def two_stage(self, parent_id: str | None = None) -> dict[str, Any] | None:
        """``{"parent": run, "es": run, "ppo": run}`` of a two-stage run (newest finished one
        of experiment ``bldg-two-stage`` with both children unless ``parent_id`` is given)."""
        parents = (
            [self.get(parent_id)] if parent_id else self.experiment_runs("bldg-two-stage", "tags.stage = 'parent'")
        )
        for p in parents:
            kids = self.children(p.info.run_id)
            es = [k for k in kids if k.data.tags.get("stage") == "es"]
            ppo = [k for k in kids if k.data.tags.get("stage") == "ppo"]
            if es or ppo or parent_id:
                return {"parent": p, "es": es[0] if es else None, "ppo": ppo[0] if ppo else None}
        return None

    def es_finetune(self, run_ids: list[str] | None = None, limit: int = 5) -> list:
        """ES fine-tuning ablation runs (``bldg-es`` runs with an ``init_policy``)."""
        if run_ids:
            return [self.get(r) for r in run_ids]
        return [r for r in self.experiment_runs("bldg-es") if param(r, "init_policy") is not None][:limit]

    def dpc(self, run_ids: list[str] | None = None, limit: int = 3) -> list:
        if run_ids:
            return [self.get(r) for r in run_ids]
        return [r for r in self.experiment_runs("bldg-dpc") if r.info.status == "FINISHED"][:limit]

    def ppo_scratch(self, run_ids: list[str] | None = None) -> list:
        """PPO runs from scratch (tag ``init = scratch``, not a two-stage child): the newest
        finished run of each ``ppo.num_envs`` (one sweep), or exactly ``run_ids``."""
        if run_ids:
            return [self.get(r) for r in run_ids]
        newest: dict[str, Any] = {}
        for r in self.experiment_runs("bldg-ppo", "tags.init = 'scratch'"):  # newest first
            if r.info.status == "FINISHED" and not r.data.tags.get("mlflow.parentRunId"):
                newest.setdefault(r.data.params.get("ppo.num_envs", "?"), r)
        return list(newest.values())


def param(run, key: str) -> str | None:
    """A run's param as logged (MLflow stores strings), None where absent or logged as null."""
    v = run.data.params.get(key)
    return None if v in (None, "", "None", "null") else v


def run_label(run) -> str:
    return f"{run.info.run_name or run.info.run_id[:8]} ({run.info.run_id[:8]})"
