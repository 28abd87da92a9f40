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
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from torchrl_bldg.harness.policies import SEED_SEP

#: controllers in the order the paper reports them (others follow alphabetically)
CONTROLLER_ORDER = ("RL-PPO", "RL-ES", "RL-DPC", "ES→DPC", "MPC-ROM", "MPC-ROM-OF", "MPC-LIN", "oracle", "rule-based")
PLANTS = ("rom", "energyplus")
PLANT_LABEL = {"rom": "ROM", "energyplus": "EnergyPlus"}
REQUIRED_FILES = ("table_iii.csv", "kpis.csv", "traces.csv.gz", "results.json", "cases.json")


#: the controller name of one training seed of a learner in an evaluation: ``<learner>#s<seed>``
#: (``SEED_SEP`` from ``torchrl_bldg.harness.policies``, which writes them for ``recipes/evaluate.py``)
SEED_NAME = re.compile(rf"^(?P<learner>.+){re.escape(SEED_SEP)}(?P<seed>[0-9]+)$")


def split_seed(name: str) -> tuple[str, int | None]:
    """The naming convention of several seeds of one learner in one evaluation:
    ``"RL-PPO#s2"`` → ``("RL-PPO", 2)``; a name without ``#s<seed>`` (an MPC, rule-based, a
    learner evaluated with one seed) → ``(name, None)``, a single row."""
    m = SEED_NAME.match(str(name))
    return (m["learner"], int(m["seed"])) if m else (str(name), None)


def seed_name(learner: str, seed: int) -> str:
    """The inverse of :func:`split_seed`: ``("RL-PPO", 2)`` → ``"RL-PPO#s2"``."""
    return f"{learner}{SEED_SEP}{int(seed)}"


def order_controllers(names) -> list[str]:
    """The paper's order (:data:`CONTROLLER_ORDER`, others alphabetically); a variant
    (``ES→DPC (ensemble)``) after its base name; the seeds of one learner (``RL-PPO#s0``,
    ``RL-PPO#s1``) in the learner's place, by seed."""
    names = list(dict.fromkeys(names))

    def key(n: str):
        learner, seed = split_seed(n)
        base = learner.split(" (")[0]  # a variant (``ES→DPC (ensemble)``, ``MPC-ROM (persistence)``) after its base
        rank = CONTROLLER_ORDER.index(base) if base in CONTROLLER_ORDER else len(CONTROLLER_ORDER)
        return (rank, base if rank == len(CONTROLLER_ORDER) else "", learner, -1 if seed is None else seed)

    return sorted(names, key=key)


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

    def two_stage_seeds(self, parent_ids: list[str] | None = None, scan: int = 50) -> list[dict[str, Any]]:
        """The two-stage runs (:meth:`two_stage` dicts) of one configuration over its training
        seeds: exactly ``parent_ids``, or the newest one and every other parent (of the ``scan``
        newest) whose ES and PPO children have its config but another ``seed`` (one run per seed,
        the newest; :func:`config_key`)."""
        if parent_ids:
            return [t for t in (self.two_stage(p) for p in parent_ids) if t is not None]
        first = self.two_stage()
        if first is None:
            return []

        def key(t: dict[str, Any]) -> tuple:
            return (
                t["parent"].data.tags.get("local"),
                *(None if t[k] is None else config_key(t[k]) for k in ("es", "ppo")),
            )

        def seed(t: dict[str, Any]) -> int | None:
            return next((seed_of(t[k]) for k in ("es", "ppo") if t[k] is not None), None)

        group, seeds = [first], {seed(first)}
        if None in seeds:  # runs without a seed param: the newest alone, as before seeds
            return group
        for p in self.experiment_runs("bldg-two-stage", "tags.stage = 'parent'")[:scan]:
            if p.info.run_id == first["parent"].info.run_id:
                continue
            t = self.two_stage(p.info.run_id)
            if t is not None and (t["es"] or t["ppo"]) and seed(t) not in seeds and key(t) == key(first):
                group.append(t)
                seeds.add(seed(t))
        return sorted(group, key=seed)

    def es_finetune(self, run_ids: list[str] | None = None, limit: int = 5) -> list:
        """ES fine-tuning ablation runs (``bldg-es`` runs with an ``init_policy``): exactly
        ``run_ids``, or the seeds of the ``limit`` newest configurations (:func:`group_seeds`)."""
        if run_ids:
            return [self.get(r) for r in run_ids]
        rs = [r for r in self.experiment_runs("bldg-es") if param(r, "init_policy") is not None]
        return [r for g in group_seeds(rs)[:limit] for r in g]

    def dpc(self, run_ids: list[str] | None = None, limit: int = 3) -> list:
        """Finished DPC runs: exactly ``run_ids``, or the seeds of the ``limit`` newest configurations."""
        if run_ids:
            return [self.get(r) for r in run_ids]
        rs = [r for r in self.experiment_runs("bldg-dpc") if r.info.status == "FINISHED"]
        return [r for g in group_seeds(rs)[:limit] for r in g]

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


#: params that name a run rather than configure it (with ``tracking.*`` and ``derived.*`` but
#: ``derived.val_protocol``): runs equal in every other param are seeds of one configuration
RUN_IDENTITY_PARAMS = ("seed", "run_name", "output_dir", "init_policy", "train.env_steps_offset")
RUN_IDENTITY_PREFIXES = ("tracking.", "derived.")


def seed_of(run) -> int | None:
    """The training seed of a run (its ``seed`` param), None when not logged."""
    v = param(run, "seed")
    try:
        return None if v is None else int(v)
    except ValueError:
        return None


def config_key(run) -> tuple:
    """A run's configuration without what names the run (:data:`RUN_IDENTITY_PARAMS`): two runs
    with equal keys and different seeds are seeds of one configuration. Whether it started from a
    policy (``init_policy`` set) is part of the configuration; which policy is not (each seed
    starts from its own upstream policy)."""
    p = run.data.params
    kept = {
        k: v
        for k, v in p.items()
        if k not in RUN_IDENTITY_PARAMS and (not k.startswith(RUN_IDENTITY_PREFIXES) or k == "derived.val_protocol")
    }
    return (param(run, "init_policy") is not None, *sorted(kept.items()))


def group_seeds(runs) -> list[list]:
    """Runs (newest first) → the runs of each configuration (:func:`config_key`) over its seeds,
    configurations in first-seen order, one run per seed (the first seen, i.e. the newest),
    sorted by seed. A run without a ``seed`` param is a group of its own."""
    groups: dict[Any, list] = {}
    for r in runs:
        s = seed_of(r)
        g = groups.setdefault(("run", r.info.run_id) if s is None else config_key(r), [])
        if s is None or all(seed_of(x) != s for x in g):
            g.append(r)
    return [sorted(g, key=lambda r: seed_of(r) or 0) for g in groups.values()]


def run_label(run) -> str:
    return f"{run.info.run_name or run.info.run_id[:8]} ({run.info.run_id[:8]})"


def own_rom_traces(ev: EvalRun, folders) -> tuple[Any, dict[str, str]]:
    """The ROM-plant traces of evaluation runs on other ROMs (``--own-rom``: each learner on the ROM it
    was trained on, e.g. ``env.dataset=<round folder>``), checked to have ``ev``'s cases; and
    ``{controller: dataset}``."""
    import yaml

    frames, where = [], {}
    for f in folders or ():
        o = EvalRun.load(f)
        if sorted(map(str, o.cases)) != sorted(map(str, ev.cases)):
            raise ValueError(
                f"--own-rom {f}: its cases differ from the evaluation's ({len(o.cases)} vs {len(ev.cases)})"
            )
        t = o.traces[o.traces["plant"] == "rom"]
        if t.empty:
            raise ValueError(f"--own-rom {f}: no ROM-plant traces (run it with plant=rom)")
        ds = (yaml.safe_load((Path(f) / "config.yaml").read_text()).get("env") or {}).get("dataset")
        where |= {c: str(ds) for c in t["controller"].unique()}
        frames.append(t)
    return (pd.concat(frames, ignore_index=True) if frames else None), where
