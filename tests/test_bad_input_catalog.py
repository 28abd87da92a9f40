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

    from torchrl_bldg.recipe import run_cli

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


def test_the_docs_table_is_the_one_the_code_produces():
    """Last: the table of every case above, as committed in docs/BAD_INPUT.md."""
    if len(ROWS) < len(RECIPE_CASES) + 10 + 3:
        pytest.skip("run the whole file to build the table")
    esc = lambda s: s.replace("|", "\\|")  # noqa: E731
    lines = ["| area | bad input | outcome | the one line |", "|---|---|---|---|"]
    lines += [f"| {a} | `{esc(i)}` | {o} | {esc(m)} |" for a, i, o, m in sorted(ROWS.values(), key=lambda r: r[0])]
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
