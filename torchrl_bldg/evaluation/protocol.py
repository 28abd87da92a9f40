"""The evaluation protocol (PROBLEM.md §7, paper §V): any mix of controllers on identical cases.

Controllers are described by picklable :class:`ControllerSpec` objects (built in the
worker that runs them, so Pyomo models and solver state never cross processes):

* ``policy`` — a neural policy (``module.act`` or a callable on normalized tensors),
  e.g. loaded by the recipe with ``torchrl_bldg.tracking.load_policy(uri)``; named
  ``RL-ES`` / ``RL-PPO`` / ``RL-DPC`` from the registered model name, or any given name;
  its cases run in an env of its own observation spec (``policy.obs_spec``: zone history,
  forecasts; a plain callable reads the paper's), on the ROM and on the plant;
* ``mpc`` — :class:`~torchrl_bldg.control.MPCController` on the env's ROM with the env's
  exogenous series as perfect forecast: ``MPC-ROM`` (exact ROM, h = 48), ``MPC-ROM-OF``
  (MPC-ROM with a per-zone disturbance estimate: offset-free), ``MPC-LIN`` (linearized,
  h = 48), ``oracle`` (exact ROM, shrinking horizon to midnight: a bound). Each also with a
  fixed forecast mode (``control/forecast.py``): the key ``<key>-persistence`` /
  ``<key>-noisy`` (e.g. ``mpc-rom-of-persistence``, table name ``MPC-ROM-OF (persistence)``);
  the plain key takes ``mpc_options["forecast"]`` (default perfect; the table name says a
  mode that is not perfect);
* ``rule-based`` — :class:`~torchrl_bldg.control.RuleBasedController`.

:func:`run_protocol` runs every controller on every case (default
:func:`torchrl_bldg.data.dr.evaluation_cases`: Aug 1–10 × {no DR, the seeded DR event})
on the ROM env (``plant="rom"``), on the EnergyPlus plant (``"energyplus"``) or both.
Policies and the rule-based controller run all ROM cases in one batched env in the
driver; every MPC case and every EnergyPlus case is one work item of
:func:`.parallel.map_tasks` (a local process pool, or Ray with ``backend="ray"``).
The returned :class:`ProtocolResult` holds every :class:`~.rollout.EpisodeResult`; all
tables are computed from the traces (:func:`kpi_rows`, :func:`table_iii`, :func:`kpi_table`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ..control.forecast import FORECAST_MODES
from ..data.dr import EpisodeSpec, evaluation_cases
from .energyplus import PlantOptions, run_plant_case
from .kpis import ID_COLUMNS, KPI_KEYS, episode_kpis
from .parallel import map_tasks
from .rollout import Actor, ControllerActor, EpisodeResult, PolicyActor, make_eval_env, rollout

PLANTS: tuple[str, ...] = ("rom", "energyplus")
KINDS: tuple[str, ...] = ("policy", "mpc", "rule-based")
_BASE_CONTROLLERS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "rule-based": ("rule-based", "rule-based", {}),
    "mpc-rom": ("MPC-ROM", "mpc", {"horizon": 48, "linearized": False}),
    "mpc-rom-of": ("MPC-ROM-OF", "mpc", {"horizon": 48, "linearized": False, "offset_free": True}),
    "mpc-lin": ("MPC-LIN", "mpc", {"horizon": 48, "linearized": True}),
    "oracle": ("oracle", "mpc", {"horizon": None, "linearized": False}),
}
#: standard classical controllers: config name → (table name, kind, options); every MPC also
#: as ``<key>-<mode>`` with its forecast mode fixed (``mpc-rom-of-persistence`` →
#: ``MPC-ROM-OF (persistence)``), so forecast modes sit side by side in one evaluation
STANDARD_CONTROLLERS: dict[str, tuple[str, str, dict[str, Any]]] = {
    **_BASE_CONTROLLERS,
    **{
        f"{key}-{mode}": (f"{name} ({mode})", kind, {**opts, "forecast": mode})
        for key, (name, kind, opts) in _BASE_CONTROLLERS.items()
        if kind == "mpc"
        for mode in FORECAST_MODES
        if mode != "perfect"
    },
}
#: MPC options that only matter to some MPCs: the offset-free MPC's gain, the noisy forecast's error
_OF_ONLY, _NOISY_ONLY = ("disturbance_gain",), ("forecast_noise", "forecast_seed")
#: registered model name → table name of its policy
POLICY_NAMES: dict[str, str] = {"bldg-es": "RL-ES", "bldg-ppo": "RL-PPO", "bldg-dpc": "RL-DPC"}


@dataclass
class ControllerSpec:
    """A picklable description of one controller of the protocol.

    Attributes:
        name: name in traces and tables (``RL-ES``, ``MPC-ROM``, …).
        kind: ``"policy"``, ``"mpc"`` or ``"rule-based"``.
        options: ``MPCController`` / ``RuleBasedController`` keyword arguments.
        policy: the policy module or callable (kind ``policy``).
        source: where it came from (a ``models:/…`` URI, a path), for the records.
        rom: the ROM an MPC plans with when it is not the env's (kind ``mpc``; e.g. a
            higher-order ROM, which only MPC-ROM takes, on the EnergyPlus plant).
    """

    name: str
    kind: str
    options: dict[str, Any] = field(default_factory=dict)
    policy: Any = None
    source: str | None = None
    rom: Any = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"controller {self.name!r}: kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind == "policy" and self.policy is None:
            raise ValueError(f"controller {self.name!r}: a policy controller needs its policy")

    @property
    def obs_spec(self) -> Any:
        """The observation a policy reads (its ``obs_spec``; a plain callable: the paper's), the env of its
        cases is built for it; ``None`` for the classical controllers (they read the DESIGN.md obs dict)."""
        if self.kind != "policy":
            return None
        from ..envs.layout import DEFAULT_OBS

        spec = getattr(self.policy, "obs_spec", DEFAULT_OBS)
        if spec is None:
            raise ValueError(f"controller {self.name!r}: a policy of {self.policy.obs_dim} inputs: not a building one")
        return spec

    @property
    def batched(self) -> bool:
        """Whether one object serves all cases at once (policies, the stateless rule-based)."""
        return self.kind in ("policy", "rule-based")

    def actor(self, env, n_entries: int = 1) -> Actor:
        """Build the actor for ``env`` (``n_entries`` batch entries)."""
        if self.kind == "policy":
            return PolicyActor(self.policy, self.name)
        if self.kind == "rule-based":
            from ..control import RuleBasedController

            kw = dict(self.options)
            kw.setdefault("occupied_hours", env.occupied_hours)
            return ControllerActor(RuleBasedController(**kw), self.name)
        from .closed_loop import env_exogenous, mpc_controller_class

        MPC = mpc_controller_class()
        kw = dict(self.options)
        kw.setdefault("occupied_hours", env.occupied_hours)
        rom = env.rom_params if self.rom is None else self.rom
        ctls = [MPC(rom, env_exogenous(env), **kw) for _ in range(n_entries)]
        return ControllerActor(ctls, self.name)


def policy_name(uri: str) -> str:
    """Table name of a policy URI: ``models:/bldg-es@champion`` → ``RL-ES`` (``bldg-ppo`` →
    ``RL-PPO``, ``bldg-dpc`` → ``RL-DPC``); other registered names → ``RL-<name>``; a shipped
    ``pretrained:es-dpc`` → ``RL-DPC (pretrained)``; paths → their folder name."""
    s = str(uri).rstrip("/")
    if s.startswith("pretrained:"):
        return f"RL-{s[len('pretrained:') :].split('-')[-1].upper()} (pretrained)"
    if s.startswith("models:/"):
        body = s[len("models:/") :]
        model = body.split("@", 1)[0].split("/", 1)[0]
        return POLICY_NAMES.get(model, f"RL-{model}")
    if s.startswith("runs:/"):
        return "RL-" + s[len("runs:/") :].split("/", 1)[0][:8]
    from pathlib import Path

    return Path(s).name or s


def standard_controller(key: str, mpc_options: dict[str, Any] | None = None, name: str | None = None) -> ControllerSpec:
    """A key of :data:`STANDARD_CONTROLLERS` (``rule-based``, ``mpc-rom``, ``mpc-rom-of``,
    ``mpc-lin``, ``oracle``, each MPC also as ``<key>-persistence`` / ``<key>-noisy``;
    case-insensitive) as a spec; ``mpc_options`` (e.g. ``solver``, ``horizon``, ``forecast``)
    are added to the MPCs' options (``horizon`` is ignored for the oracle, whose horizon is the
    rest of the day; ``oracle_resolve_every`` sets the oracle's ``resolve_every`` only; a key
    with a mode keeps its own ``forecast``). An option that does not concern the controller is
    left out of its options: ``disturbance_gain`` but for the offset-free MPC, the noise
    options but for the noisy forecast, ``forecast`` when it is ``perfect``. The table name
    says a forecast mode that is not perfect: ``MPC-ROM (noisy)``."""
    k = key.strip().lower()
    if k not in STANDARD_CONTROLLERS:
        raise KeyError(
            f"unknown controller {key!r}: use one of {sorted(STANDARD_CONTROLLERS)} "
            "or a policy URI (models:/…, runs:/…, pretrained:…, a path)"
        )
    table_name, kind, opts = STANDARD_CONTROLLERS[k]
    opts = dict(opts)
    if kind == "mpc":
        extra = dict(mpc_options or {})
        oracle_every = extra.pop("oracle_resolve_every", None)
        if opts["horizon"] is None:  # the oracle (any forecast mode)
            extra.pop("horizon", None)
            if oracle_every is not None:  # the oracle's own re-planning interval (a whole-day NLP per solve)
                extra["resolve_every"] = int(oracle_every)
        fixed = "forecast" in opts
        if fixed:
            extra.pop("forecast", None)
        opts.update(extra)
        mode = opts.get("forecast", "perfect")
        if mode not in FORECAST_MODES:
            raise ValueError(f"forecast={mode!r}: use one of {', '.join(FORECAST_MODES)}")
        drop = (() if opts.get("offset_free") else _OF_ONLY) + (() if mode == "noisy" else _NOISY_ONLY)
        drop += ("forecast",) if mode == "perfect" else ()
        opts = {o: v for o, v in opts.items() if o not in drop}
        if mode != "perfect" and not fixed:
            table_name = f"{table_name} ({mode})"
    return ControllerSpec(name or table_name, kind, opts, source=k)


def parse_controller_entry(entry: str) -> tuple[str | None, str]:
    """``"NAME=source"`` → ``(NAME, source)``; ``"source"`` → ``(None, source)``."""
    s = str(entry).strip()
    head, sep, tail = s.partition("=")
    if sep and ":" not in head and "/" not in head:
        return head.strip(), tail.strip()
    return None, s


def build_controllers(
    entries: Sequence[str], mpc_options: dict[str, Any], load: Callable[[str], tuple[Any, dict[str, Any]]]
) -> tuple[list[ControllerSpec], dict[str, dict[str, Any]]]:
    """Controller entries (``rule-based``, ``mpc-rom``, ``mpc-lin``, ``mpc-rom-of``, ``oracle``, each
    MPC also as ``<key>-persistence`` / ``<key>-noisy``, a policy URI or
    path, ``NAME=<entry>``) → specs and the record of where each came from; ``load(source)`` →
    ``(policy, record)`` loads a policy (the recipe's registry access). Every entry is checked here,
    before anything runs: a misspelled controller gets a "did you mean", a name may appear once."""
    import difflib
    from pathlib import Path

    if not entries:
        raise ValueError("controllers=[]: name at least one controller or policy")
    specs, records = [], {}
    for entry in entries:
        name, source = parse_controller_entry(entry)
        if source.lower() in STANDARD_CONTROLLERS:
            spec = standard_controller(source, mpc_options, name)
            rec = {"kind": spec.kind, "source": source, "options": spec.options}
        elif "/" in source or ":" in source or Path(source).exists():
            try:
                policy, rec = load(source)
            except Exception as e:
                raise ValueError(
                    f"controllers: cannot load policy {source!r} "
                    f"({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})"
                ) from None
            spec, rec = (
                ControllerSpec(name or policy_name(source), "policy", policy=policy.eval(), source=source),
                {"kind": "policy", **rec},
            )
        else:
            hint = difflib.get_close_matches(source.lower(), list(STANDARD_CONTROLLERS), n=1, cutoff=0.6)
            raise ValueError(
                f"controllers: unknown controller {source!r}"
                + (f" — did you mean '{hint[0]}'?" if hint else "")
                + f" (use one of {sorted(STANDARD_CONTROLLERS)}, a policy URI models:/…, runs:/…, "
                "pretrained:es-dpc|es-ppo or a policy folder)"
            )
        if spec.name in records:
            raise ValueError(f"controllers: {spec.name!r} appears twice; give each entry its own name (NAME=<entry>)")
        specs.append(spec)
        records[spec.name] = rec
    return specs, records


def plan_with_rom(specs: Sequence[ControllerSpec], records: dict[str, dict[str, Any]], path: str, dataset: Any) -> None:
    """Every MPC entry of ``specs`` plans with the ROM file ``path`` (``rom.json`` layout, any
    order) instead of the env's; its record says which (path, orders, SHA-256). The file is checked
    on load (:meth:`~torchrl_bldg.building.rom.ARXParams.load`: shapes, finite values) and must be
    fitted on ``dataset`` (its ``meta.dataset_values_sha256``, when it records one, is the dataset's
    excitation trace digest); every MPC variant takes any order. Raises ``ValueError`` / ``OSError`` with one line."""
    from pathlib import Path

    from ..building.rom import ARXParams
    from ..building.rom_lagged import check_stable
    from ..data.dataset import check_fitted_on, file_sha256

    f = Path(path)
    if not f.is_file():
        raise FileNotFoundError(f"no ROM file {f}")
    try:
        params = ARXParams.load(f)
    except (ValueError, KeyError, TypeError) as e:  # json.JSONDecodeError is a ValueError
        raise ValueError(f"not a valid ROM file ({type(e).__name__}: {e})") from None
    check_fitted_on(f, params.meta.get("dataset_values_sha256"), dataset.meta, dataset.folder)
    check_stable(params, f"ROM file {f}")
    mpcs = [s for s in specs if s.kind == "mpc"]
    if not mpcs:
        raise ValueError("no MPC entry in controllers to plan with it")
    for s in mpcs:
        s.rom = params
        records[s.name]["rom"] = {"path": str(f), "n_a": params.n_a, "n_b": params.n_b, "sha256": file_sha256(f)}


# ----------------------------------------------------------------------------- work items
@dataclass
class WorkItem:
    """One unit of work: a controller on some cases of one plant."""

    spec: ControllerSpec
    cases: list[EpisodeSpec]
    plant: str
    env_kwargs: dict[str, Any] | None = None
    plant_options: PlantOptions | None = None


def run_item(item: WorkItem) -> list[EpisodeResult]:
    """Run one :class:`WorkItem` (in a worker or in-process): a policy in an env of its own observation spec."""
    kw = item.env_kwargs if item.spec.kind != "policy" else {**(item.env_kwargs or {}), "obs": item.spec.obs_spec}
    if item.plant == "rom":
        env = make_eval_env(item.cases, kw)
        actor = item.spec.actor(env, len(item.cases))
        return rollout(env, actor, item.cases)
    if item.plant == "energyplus":
        out = []
        for case in item.cases:
            env = make_eval_env([case], kw)
            out.append(run_plant_case(item.spec.actor(env, 1), case, env, item.plant_options))
        return out
    raise ValueError(f"unknown plant {item.plant!r} (use one of {PLANTS})")


def _postfix(res: list[EpisodeResult]) -> str:
    r = res[-1]
    return f"{r.plant} {r.controller} {r.spec.label}: cost {r.totals['cost']:.1f}"


@dataclass
class ProtocolResult:
    """All episodes of a protocol run, with the tables computed from their traces."""

    results: list[EpisodeResult]
    cases: list[EpisodeSpec]
    controllers: list[ControllerSpec]

    def traces(self) -> pd.DataFrame:
        """Long-format traces: :data:`~.kpis.ID_COLUMNS` + :data:`~.kpis.TRACE_COLUMNS`."""
        frames = []
        for r in self.results:
            frames.append(pd.concat([pd.DataFrame(episode_ids(r), index=r.trace.index), r.trace], axis=1))
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=list(ID_COLUMNS))

    def kpis(self) -> pd.DataFrame:
        """One row per (plant, controller, case): ids, KPIs and controller statistics."""
        return kpi_rows(self.results)

    def table_iii(self) -> pd.DataFrame:
        return table_iii(self.kpis())

    def kpi_table(self) -> pd.DataFrame:
        return kpi_table(self.kpis())

    def metrics(self) -> dict[str, float]:
        """Table III and the KPI table as flat MLflow metrics: ``<plant>/<controller>/cost_dr``,
        ``…/cost_non_dr`` and ``<plant>/<controller>/<day type>/<KPI>`` (NaNs left out)."""
        m: dict[str, float] = {}
        for _, r in self.table_iii().iterrows():
            m |= {
                f"{r['plant']}/{r['controller']}/cost_non_dr": float(r["non_dr"]),
                f"{r['plant']}/{r['controller']}/cost_dr": float(r["dr"]),
            }
        kpis = (
            "occupied_discomfort_Kh",
            "energy",
            "peak_power",
            "dr_energy_above_limit_kwh",
            "dr_max_exceedance_kw",
            "decision_time_mean_s",
        )
        for _, r in self.kpi_table().iterrows():
            m |= {f"{r['plant']}/{r['controller']}/{r['day_type']}/{k}": float(r[k]) for k in kpis}
        return {k: v for k, v in m.items() if v == v}  # NaNs left out; TrackingRun makes the names MLflow-safe

    def results_json(self) -> dict[str, Any]:
        """``{"rom": {"<controller>": {"non_dr": mean daily cost, "dr": …}}, "energyplus": {…}}``."""
        return results_dict(self.table_iii())


def episode_ids(r: EpisodeResult) -> dict[str, Any]:
    """The :data:`~.kpis.ID_COLUMNS` of one episode: plant, controller, case label, month, day, has_dr."""
    s = r.spec
    return {
        "plant": r.plant,
        "controller": r.controller,
        "case": s.label,
        "month": s.month,
        "day": s.day,
        "has_dr": int(s.dr is not None),
    }


def kpi_rows(results: Sequence[EpisodeResult]) -> pd.DataFrame:
    """One row per episode: ``plant, controller, case, month, day, has_dr`` and its totals
    (KPIs recomputed from the trace with :func:`~.kpis.episode_kpis`)."""
    rows = []
    for r in results:
        extra = {k: v for k, v in r.totals.items() if k.startswith(("ctl_", "plant_"))}
        rows.append({**episode_ids(r), **episode_kpis(r.trace), **extra})
    return pd.DataFrame(rows)


def table_iii(kpis: pd.DataFrame) -> pd.DataFrame:
    """The paper's Table III: mean daily cost per (plant, controller) on non-DR and DR days
    (columns ``plant, controller, non_dr, dr, n_non_dr, n_dr``), controllers in first-seen order."""
    rows = []
    for (plant, ctl), g in kpis.groupby(["plant", "controller"], sort=False):
        nd, d = g[g["has_dr"] == 0], g[g["has_dr"] == 1]
        rows.append(
            {
                "plant": plant,
                "controller": ctl,
                "non_dr": float(nd["cost"].mean()) if len(nd) else float("nan"),
                "dr": float(d["cost"].mean()) if len(d) else float("nan"),
                "n_non_dr": len(nd),
                "n_dr": len(d),
            }
        )
    return pd.DataFrame(rows)


def kpi_table(kpis: pd.DataFrame) -> pd.DataFrame:
    """Mean daily KPIs per (plant, controller, DR / non-DR day) — PROBLEM.md §7 units
    (K·h, kWh, kW, s), plus the mean daily cost terms; ``dr_max_exceedance_kw`` is the
    maximum over the days, ``decision_time_p95_s`` the maximum of the daily p95."""
    rows = []
    for (plant, ctl, has_dr), g in kpis.groupby(["plant", "controller", "has_dr"], sort=False):
        row: dict[str, Any] = {
            "plant": plant,
            "controller": ctl,
            "day_type": "dr" if has_dr else "non_dr",
            "n_days": len(g),
        }
        for k in KPI_KEYS:
            if k in ("dr_max_exceedance_kw", "decision_time_p95_s"):
                row[k] = float(g[k].max())
            else:
                row[k] = float(g[k].mean())
        rows.append(row)
    return pd.DataFrame(rows)


def results_dict(table: pd.DataFrame) -> dict[str, Any]:
    """Table III as ``{plant: {controller: {"non_dr": …, "dr": …}}}`` (plants present only)."""
    out: dict[str, Any] = {}
    for _, r in table.iterrows():
        out.setdefault(str(r["plant"]), {})[str(r["controller"])] = {"non_dr": float(r["non_dr"]), "dr": float(r["dr"])}
    return out


def check_identical_cases(results: Sequence[EpisodeResult]) -> None:
    """Raise ``AssertionError`` unless every (plant, controller) ran exactly the same cases."""
    seen: dict[tuple[str, str], list[tuple]] = {}
    for r in results:
        ev = None if r.spec.dr is None else (r.spec.dr.start, r.spec.dr.duration, r.spec.dr.p_limit)
        seen.setdefault((r.plant, r.controller), []).append((r.spec.month, r.spec.day, ev))
    ref = None
    for key, cases in seen.items():
        if ref is None:
            ref = (key, cases)
        elif cases != ref[1]:
            raise AssertionError(f"{key} ran cases {cases} but {ref[0]} ran {ref[1]}")


def run_protocol(
    controllers: Sequence[ControllerSpec],
    cases: Sequence[EpisodeSpec] | None = None,
    plants: Sequence[str] = ("rom",),
    env_kwargs: dict[str, Any] | None = None,
    plant_options: PlantOptions | None = None,
    backend: str = "local",
    n_workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
) -> ProtocolResult:
    """Run every controller on every case of every plant.

    Args:
        controllers: :class:`ControllerSpec` list (names must be unique).
        cases: default :func:`~torchrl_bldg.data.dr.evaluation_cases` (Aug 1–10 × {no DR, DR}).
        plants: ``"rom"`` and/or ``"energyplus"``.
        env_kwargs: :class:`~torchrl_bldg.envs.BuildingEnv` arguments (``dataset``, ``rom``…;
            float64 by default).
        plant_options: EnergyPlus settings (:class:`~.energyplus.PlantOptions`).
        backend / n_workers / address: see :func:`.parallel.map_tasks` (MPC and EnergyPlus cases).
        progress: tqdm bar.
    Returns:
        :class:`ProtocolResult` (results ordered by plant, controller, case).
    """
    cases = list(cases) if cases is not None else evaluation_cases()
    if not cases:
        raise ValueError("no cases to evaluate")
    names = [c.name for c in controllers]
    if len(set(names)) != len(names):
        raise ValueError(f"controller names must be unique, got {names}")
    for p in plants:
        if p not in PLANTS:
            raise ValueError(f"unknown plant {p!r} (use one of {PLANTS})")
    light: list[tuple[int, WorkItem]] = []
    heavy: list[tuple[int, WorkItem]] = []
    order = 0
    for plant in plants:
        for spec in controllers:
            if plant == "rom" and spec.batched:
                light.append((order, WorkItem(spec, cases, plant, env_kwargs, plant_options)))
                order += len(cases)
            else:
                for c in cases:
                    heavy.append((order, WorkItem(spec, [c], plant, env_kwargs, plant_options)))
                    order += 1
    slots: dict[int, list[EpisodeResult]] = {}
    for pos, item in light:  # seconds: batched in the driver
        slots[pos] = run_item(item)
    if heavy:
        outs = map_tasks(
            run_item,
            [it for _, it in heavy],
            backend=backend,
            n_workers=n_workers,
            address=address,
            progress=progress,
            desc="evaluation",
            postfix=_postfix,
        )
        for (pos, _), res in zip(heavy, outs):
            slots[pos] = res
    results = [r for pos in sorted(slots) for r in slots[pos]]
    check_identical_cases(results)
    return ProtocolResult(results, cases, list(controllers))


def summary_ratios(table: pd.DataFrame, reference: str = "MPC-ROM") -> pd.DataFrame:
    """Each controller's mean daily cost divided by ``reference``'s, per plant (NaN when absent)."""
    rows = []
    for plant, g in table.groupby("plant", sort=False):
        ref = g[g["controller"] == reference]
        for _, r in g.iterrows():
            rn = float(ref["non_dr"].iloc[0]) if len(ref) else np.nan
            rd = float(ref["dr"].iloc[0]) if len(ref) else np.nan
            rows.append(
                {
                    "plant": plant,
                    "controller": r["controller"],
                    f"non_dr_vs_{reference}": r["non_dr"] / rn,
                    f"dr_vs_{reference}": r["dr"] / rd,
                }
            )
    return pd.DataFrame(rows)
