"""The catalogue of bad input the suite covers, each with its one-line message; it writes
``docs/BAD_INPUT.md`` (``TORCHRL_BLDG_WRITE_DOCS=1 pytest tests/test_bad_input_catalog.py``) and
otherwise checks that the committed table is the one the code produces today.

Every case must give exactly one line (a CLI: on stderr with the exit status it names; a
library call: the exception's message), containing the expected text, and write nothing it
should not. Paths under the test's temporary folder are shown as ``<tmp>``.
"""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "BAD_INPUT.md"
sys.path.insert(0, str(ROOT / "recipes"))
ROWS: dict[str, tuple[str, str, str, str]] = {}  # id -> (area, input, outcome, message)


def recipe_cli(name: str, argv: list[str], capsys) -> tuple[int, str]:
    import importlib

    from torchrl_bldg.harness import run_cli

    mod = importlib.import_module(name)
    code = run_cli(mod.main, mod.DEFAULT_CONFIG, mod.__doc__, argv=["--no-progress", *argv])
    return code, capsys.readouterr().err.strip()


def tool_cli(main, argv: list[str], capsys) -> tuple[int, str]:
    from torchrl_bldg.cli import run_main

    code = run_main(main, argv)
    return code, capsys.readouterr().err.strip()


def _tampa_epw_with(tmp_path: Path, line_no: int, field: int, text: str) -> Path:
    from torchrl_bldg.energyplus.cosim import DEFAULT_EPW
    from torchrl_bldg.energyplus.model import weather_path

    lines = weather_path(DEFAULT_EPW).read_text().splitlines()
    f = lines[line_no - 1].split(",")
    f[field - 1] = text
    lines[line_no - 1] = ",".join(f)
    p = tmp_path / "edited.epw"
    p.write_text("\n".join(lines) + "\n")
    return p


# (id, area, input shown in the table, recipe or None, argv) — recipe command lines
RECIPE_CASES = [
    ("es-unknown-key", "recipes/es.py", "es.lrr=1", "es", ["es.lrr=1"], "did you mean 'es.lr'"),
    ("es-type", "recipes/es.py", "es.lr=abc", "es", ["es.lr=abc"], "expected a number"),
    ("es-inf", "recipes/es.py", "es.lr=inf", "es", ["es.lr=inf"], "must be a finite number > 0"),
    ("es-population", "recipes/es.py", "es.population_size=1", "es", ["es.population_size=1"], "must be >= 2"),
    ("es-hidden", "recipes/es.py", "policy.hidden=[]", "es", ["policy.hidden=[]"], "positive widths"),
    ("es-day", "recipes/es.py", "validation.days=[[7,32]]", "es", ["validation.days=[[7,32]]"], "not a calendar day"),
    ("es-backend", "recipes/es.py", "backend.name=slurm", "es", ["backend.name=slurm"], "use 'local' or 'ray'"),
    ("es-sweep", "recipes/es.py", "es.lr=1e-5,1e-6 (no -m)", "es", ["es.lr=1e-5,1e-6"], "run with -m"),
    ("es-add", "recipes/es.py", "+extra.key=1", "es", ["+extra.key=1"], "only key=value overrides"),
    ("es-option", "recipes/es.py", "--bogus", "es", ["--bogus"], "unknown option --bogus"),
    ("es-resume-none", "recipes/es.py", "--resume /nonexistent", "es", ["--resume", "/nonexistent"], "no config.yaml"),
    (
        "es-init",
        "recipes/es.py",
        "init_policy=/nonexistent",
        "es",
        ["init_policy=/nonexistent"],
        "no such policy folder",
    ),
    ("ppo-workers", "recipes/ppo.py", "ppo.num_workers=3", "ppo", ["ppo.num_workers=3"], "must be a multiple"),
    ("ppo-task", "recipes/ppo.py", "task.name=tracking", "ppo", ["task.name=tracking"], "building env only"),
    ("dpc-schedule", "recipes/dpc.py", "dpc.schedule=step", "dpc", ["dpc.schedule=step"], "use one of"),
    ("two-stage-local", "recipes/two_stage.py", "local=sac", "two_stage", ["local=sac"], "use 'ppo'"),
    (
        "two-stage-stage-key",
        "recipes/two_stage.py",
        "es.overrides=['es.lrr=1']",
        "two_stage",
        ["es.overrides=['es.lrr=1']"],
        "did you mean 'es.lr'",
    ),
    (
        "eval-controller",
        "recipes/evaluate.py",
        "controllers=[mpc-romm]",
        "evaluate",
        ["controllers=[mpc-romm]"],
        "did you mean 'mpc-rom'",
    ),
    (
        "eval-twice",
        "recipes/evaluate.py",
        "controllers=[rule-based,rule-based]",
        "evaluate",
        ["controllers=[rule-based,rule-based]"],
        "appears twice",
    ),
    ("eval-horizon", "recipes/evaluate.py", "mpc.horizon=0", "evaluate", ["mpc.horizon=0"], "must be >= 1 steps"),
    ("eval-plant", "recipes/evaluate.py", "plant=plant", "evaluate", ["plant=plant"], "must be one of"),
    (
        "eval-day",
        "recipes/evaluate.py",
        "cases.days=[[12,24]] (not in the dataset)",
        "evaluate",
        ["controllers=[rule-based]", "cases.days=[[12,24]]"],
        "not a usable day",
    ),
]


@pytest.mark.parametrize("case_id, area, shown, recipe, argv, expect", RECIPE_CASES, ids=[c[0] for c in RECIPE_CASES])
def test_recipe_command_lines(tmp_path, capsys, case_id, area, shown, recipe, argv, expect):
    code, err = recipe_cli(recipe, [f"output_dir={tmp_path / 'out'}", *argv], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and expect in err, (code, err)
    assert not (tmp_path / "out").exists(), "nothing is written for bad input"
    ROWS[case_id] = (area, shown, "exit 2", err.replace(str(tmp_path), "<tmp>"))


def _library_cases(tmp_path: Path):
    """(id, area, input shown, zero-argument callable that must raise, expected text)."""
    from torchrl_bldg.data.dr import DREvent
    from torchrl_bldg.envs import BuildingEnv
    from torchrl_bldg.modules import PolicyMLP
    from torchrl_bldg.tracking import load_checkpoint, load_policy, save_checkpoint, save_policy

    env = BuildingEnv(1)
    env.reset()
    pol3 = save_policy(PolicyMLP(out_dim=3, hidden=(8,), seed=0), tmp_path / "pol3")
    odd = save_policy(PolicyMLP(hidden=(8,), seed=0), tmp_path / "odd")
    rec = json.loads((odd / "policy.json").read_text())
    (odd / "policy.json").write_text(json.dumps({**rec, "loader": "mine"}))
    ck = save_checkpoint(tmp_path / "ckpt", 1, {"x": torch.zeros(3)})
    ck.write_bytes(ck.read_bytes()[:-8])

    def step(action):
        return lambda: env.step(env.reset().set("action", action))

    def check_epw(line, field, text):
        from torchrl_bldg.energyplus.cosim import check_epw as check

        return lambda: check(_tampa_epw_with(tmp_path, line, field, text))

    return [
        ("env-batch", "envs.BuildingEnv", "BuildingEnv(2.5)", lambda: BuildingEnv(2.5), "batch"),
        (
            "env-int-action",
            "envs.BuildingEnv",
            "an integer action tensor",
            step(torch.zeros(1, 6, dtype=torch.long)),
            "dtype",
        ),
        ("env-nan-action", "envs.BuildingEnv", "a NaN action", step(torch.full((1, 6), float("nan"))), "NaN"),
        ("env-shape", "envs.BuildingEnv", "an action of shape (1, 5)", step(torch.zeros(1, 5)), "(1, 6)"),
        (
            "dr-past-midnight",
            "data.dr",
            "DREvent(start=280, duration=100)",
            lambda: DREvent(start=280, duration=100, p_limit=40.0),
            "past the end of its day",
        ),
        (
            "policy-actions",
            "tracking.load_policy",
            "a 3-action policy where 6 are expected",
            lambda: load_policy(pol3, action_dim=6),
            "size 3",
        ),
        (
            "policy-fields",
            "tracking.load_policy",
            "policy.json with an unknown field",
            lambda: load_policy(odd),
            "unknown fields",
        ),
        (
            "checkpoint-truncated",
            "tracking.load_checkpoint",
            "a truncated checkpoint",
            lambda: load_checkpoint(ck),
            "SHA-256 mismatch",
        ),
        (
            "epw-range",
            "energyplus.check_epw",
            "a dry bulb of 1e6 °C",
            check_epw(301, 7, "1e6"),
            "outside -70 < value < 70",
        ),
        (
            "epw-type",
            "energyplus.check_epw",
            "a non-numeric global horizontal radiation",
            check_epw(301, 14, "x"),
            "not a number",
        ),
    ]


def test_library_calls(tmp_path):
    for case_id, area, shown, call, expect in _library_cases(tmp_path):
        with pytest.raises(Exception) as e:
            call()
        msg = str(e.value)
        assert "\n" not in msg and expect in msg, (case_id, msg)
        ROWS[case_id] = (area, shown, type(e.value).__name__, msg.replace(str(tmp_path), "<tmp>"))


def test_tool_command_lines(tmp_path, capsys):
    from analysis import merge_eval
    from torchrl_bldg.generation import generate
    from torchrl_bldg.tracking import sync

    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x").write_text("1")
    cases = [
        (
            "generate-epw",
            "torchrl_bldg.generation.generate",
            "--epw /nonexistent.epw",
            generate.main,
            ["--epw", "/nonexistent.epw", "--out", str(tmp_path / "g")],
            2,
            "nonexistent",
        ),
        (
            "merge-into-input",
            "analysis.merge_eval",
            "--out one of the inputs",
            merge_eval.main,
            [str(tmp_path / "a"), str(tmp_path / "a"), "--out", str(tmp_path / "a")],
            2,
            "error",
        ),
        (
            "sync-not-a-run",
            "torchrl_bldg.tracking.sync",
            "a folder that is not a run",
            sync.main,
            [str(tmp_path / "a"), "--tracking-uri", f"sqlite:///{tmp_path / 'none.db'}"],
            2,
            "error",
        ),
    ]
    for case_id, area, shown, main, argv, want, expect in cases:
        code, err = tool_cli(main, argv, capsys)
        assert code == want and len(err.splitlines()) == 1 and expect in err, (case_id, code, err)
        ROWS[case_id] = (area, shown, f"exit {code}", err.replace(str(tmp_path), "<tmp>"))
    assert not (tmp_path / "g").exists()


def _other_traces_cases(tmp_path: Path):
    """A dataset folder whose rom.json was fitted on other traces, and one whose ensemble has an unstable member."""
    import shutil

    from torchrl_bldg.building.rom import save_rom_ensemble
    from torchrl_bldg.data.dataset import BuildingDataset
    from torchrl_bldg.envs import BuildingSim
    from torchrl_bldg.generation import ensemble as ens
    from torchrl_bldg.generation.synthetic import synthetic_rom, write_synthetic_dataset

    sites = []
    for seed in (0, 1):
        ds, rom = write_synthetic_dataset(tmp_path / f"site{seed}", seed=seed)
        rom.meta = {"dataset_values_sha256": ds.meta["traces"]["excitation"]["values_sha256"]}
        rom.save(ds.folder / "rom.json")
        sites.append(BuildingDataset.load(ds.folder))
    other = tmp_path / "other"
    shutil.copytree(sites[0].folder, other)
    shutil.copy(sites[1].folder / "rom.json", other / "rom.json")
    bad = synthetic_rom()
    bad.a = bad.a * 1.2
    good = synthetic_rom()
    for m in (bad, good):
        m.meta = {"dataset_values_sha256": sites[0].meta["traces"]["excitation"]["values_sha256"]}
    unstable = tmp_path / "unstable"
    shutil.copytree(sites[0].folder, unstable)
    save_rom_ensemble([good, bad], unstable / ens.ENSEMBLE_FILE, {"dataset": ens.dataset_digests(sites[0])})
    return [
        (
            "rom-other-traces",
            "envs.BuildingSim",
            "env.dataset= a folder whose rom.json was fitted on other traces",
            lambda: BuildingSim(1, dataset=BuildingDataset.load(other)),
            "fitted on another dataset",
        ),
        (
            "ensemble-unstable",
            "envs.BuildingSim",
            "rom_ensemble=dataset with an unstable member",
            lambda: BuildingSim(1, dataset=BuildingDataset.load(unstable), rom_ensemble="dataset"),
            "member 1 is unstable",
        ),
    ]


def _round3_library_cases(tmp_path: Path):
    """The round-3 findings (issue 33) that a library call refuses."""
    import numpy as np

    from torchrl_bldg.data import pretrained
    from torchrl_bldg.energyplus.cosim import check_epw
    from torchrl_bldg.envs.gym_env import FiveZoneGymEnv

    gym = FiveZoneGymEnv()
    gym.reset()
    cases = [
        (
            "gym-bool-action",
            "envs.FiveZoneGymEnv",
            "a boolean action",
            lambda: gym.step(np.ones(6, dtype=bool)),
            "dtype bool",
        ),
        (
            "gym-noise",
            "envs.FiveZoneGymEnv",
            "init_noise_std=nan",
            lambda: FiveZoneGymEnv(init_noise_std=float("nan")),
            "must be a finite number >= 0",
        ),
        (
            "gym-option",
            "envs.FiveZoneGymEnv",
            "reset(options={'rom_membr': 0})",
            lambda: gym.reset(options={"rom_membr": 0}),
            "valid keys",
        ),
        (
            "gym-member",
            "envs.FiveZoneGymEnv",
            "reset(options={'rom_member': 5}) without an ensemble",
            lambda: gym.reset(options={"rom_member": 5}),
            "no ROM ensemble",
        ),
        (
            "epw-location",
            "energyplus.check_epw",
            "a LOCATION latitude of abc",
            lambda: check_epw(_tampa_epw_with(tmp_path, 1, 7, "abc")),
            "LOCATION header",
        ),
        (
            "pretrained-unknown",
            "tracking.load_policy",
            "pretrained:es-sac",
            lambda: pretrained.pretrained_folder("es-sac"),
            "unknown pretrained policy",
        ),
    ]
    return cases + _other_traces_cases(tmp_path)


def test_round3_library_calls(tmp_path):
    for case_id, area, shown, call, expect in _round3_library_cases(tmp_path):
        with pytest.raises(Exception) as e:
            call()
        msg = str(e.value).strip("'\"")  # a KeyError quotes its message
        assert "\n" not in msg and expect in msg, (case_id, msg)
        ROWS[case_id] = (area, shown, type(e.value).__name__, msg.replace(str(tmp_path), "<tmp>"))


def test_round3_command_lines(tmp_path, capsys):
    """The round-3 findings (issue 33) that a command refuses: exit 2, one line, nothing written or deleted."""
    from analysis import merge_eval, readme_tables
    from torchrl_bldg.generation import generate
    from torchrl_bldg.harness import policies

    notes = tmp_path / "data"
    notes.mkdir()
    (notes / "dataset.json").write_text("{}")
    (notes / "notes.md").write_text("mine")
    from test_merge_eval import eval_folder

    a, cut = eval_folder(tmp_path / "A", ["RL-PPO"], "run-a"), eval_folder(tmp_path / "cut", ["MPC-LIN"], "run-c")
    traces = cut / "traces.csv.gz"
    traces.write_bytes(traces.read_bytes()[: traces.stat().st_size // 2])
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    cases = [
        (
            "merge-force-foreign",
            "analysis.merge_eval",
            "--force --out <a dataset folder>",
            merge_eval.main,
            [str(a), str(cut), "--out", str(notes), "--force"],
            "not an evaluation or merged folder",
        ),
        (
            "merge-truncated",
            "analysis.merge_eval",
            "an input with a truncated traces.csv.gz",
            merge_eval.main,
            [str(a), str(cut), "--out", str(tmp_path / "m")],
            "truncated or damaged",
        ),
        (
            "readme-missing",
            "analysis.readme_tables",
            "--analysis <missing file>",
            readme_tables.main,
            ["--analysis", str(tmp_path / "none.json"), "--check"],
            "no such file",
        ),
        (
            "generate-ensemble",
            "torchrl_bldg.generation.generate",
            "--ensemble 100000",
            generate.main,
            ["--fit-only", "--out", str(tmp_path / "g"), "--ensemble", "100000"],
            "at most",
        ),
        (
            "policies-missing",
            "torchrl_bldg.harness.policies",
            "a run folder that does not exist",
            policies.main,
            [f"RL-ES={tmp_path / 'gone'}-s{{seed}}", "--seeds", "0"],
            "no such run folder",
        ),
    ]
    for case_id, area, shown, main, argv, expect in cases:
        code, err = tool_cli(main, argv, capsys)
        assert code == 2 and len(err.splitlines()) == 1 and expect in err, (case_id, code, err)
        ROWS[case_id] = (area, shown, "exit 2", err.replace(str(tmp_path), "<tmp>"))
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before
    assert not (tmp_path / "m").exists() and not (tmp_path / "g").exists()


ROUND3_RECIPE_CASES = [
    ("refine-range", "recipes/plant_refine.py", "rounds=-1", "plant_refine", ["rounds=-1"], "rounds=-1: must be >= 1"),
    (
        "eval-force-foreign",
        "recipes/evaluate.py",
        "force=true onto a dataset folder",
        "evaluate",
        ["controllers=[rule-based]", "force=true", "run_name=data"],
        "not an evaluation or merged folder",
    ),
]


@pytest.mark.parametrize(
    "case_id, area, shown, recipe, argv, expect", ROUND3_RECIPE_CASES, ids=[c[0] for c in ROUND3_RECIPE_CASES]
)
def test_round3_recipe_command_lines(tmp_path, capsys, case_id, area, shown, recipe, argv, expect):
    out = tmp_path / "out"
    (out / "data").mkdir(parents=True)
    (out / "data" / "dataset.json").write_text("{}")
    (out / "data" / "notes.md").write_text("mine")
    code, err = recipe_cli(recipe, [f"output_dir={out}", *argv], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and expect in err, (code, err)
    assert sorted(p.name for p in out.rglob("*")) == ["data", "dataset.json", "notes.md"], "nothing written or deleted"
    ROWS[case_id] = (area, shown, "exit 2", err.replace(str(tmp_path), "<tmp>"))


def test_the_docs_table_is_the_one_the_code_produces():
    """Last: the table of every case above, as committed in docs/BAD_INPUT.md."""
    if len(ROWS) < len(RECIPE_CASES) + 10 + 3 + len(ROUND3_RECIPE_CASES) + 8 + 5:
        pytest.skip("run the whole file to build the table")
    esc = lambda s: s.replace("|", "\\|")  # noqa: E731
    lines = ["| area | bad input | outcome | the one line |", "|---|---|---|---|"]
    digest = lambda s: re.sub(r"\b[0-9a-f]{12}…", "<sha256>…", s)  # noqa: E731  (digests vary with the files)
    rows = sorted(ROWS.values(), key=lambda r: r[0])
    lines += [f"| {a} | `{esc(i)}` | {o} | {esc(digest(m))} |" for a, i, o, m in rows]
    table = "\n".join(lines)
    head = (
        "# Bad input: what each case says\n\nGenerated by `tests/test_bad_input_catalog.py` "
        "(`TORCHRL_BLDG_WRITE_DOCS=1 pytest tests/test_bad_input_catalog.py` rewrites it); the suite checks that "
        "this table is what the code says today. A CLI prints the line on stderr (exit 2: bad input, nothing "
        "written; `--debug` or `TORCHRL_BLDG_DEBUG=1` adds the traceback); a library call raises it.\n\n"
    )
    text = head + table + "\n"
    if os.environ.get("TORCHRL_BLDG_WRITE_DOCS"):
        DOC.write_text(text)
    assert DOC.is_file() and DOC.read_text() == text, "docs/BAD_INPUT.md is stale: rerun with TORCHRL_BLDG_WRITE_DOCS=1"
