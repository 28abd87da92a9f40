"""What the evaluation tools may replace, and what a damaged or missing input does (issue 33).

* ``force=true`` (recipes/evaluate.py) and ``--force`` (analysis.merge_eval) replace only a
  folder these tools wrote (their marker, or an old evaluation / merged folder's files) and
  refuse any other folder, and a tool folder holding the user's own files: one line naming
  the folder and what is in it, exit 2, nothing written or deleted;
* ``recipes/evaluate.py --resume`` of a finished evaluation says so and changes nothing; of a
  cut one it runs it again in that folder (an evaluation keeps no partial results);
* a truncated ``traces.csv.gz`` is named (exit 2) by merge_eval and the report, which leave
  nothing behind;
* ``analysis.readme_tables`` with a named input that does not exist is an error, not
  "not measured yet".
"""

from __future__ import annotations

import gzip
import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from test_merge_eval import eval_folder, snapshot

from analysis import merge_eval, readme_tables, report
from torchrl_bldg.cli import run_main
from torchrl_bldg.evaluation.outputs import MARKER_FILE, TRACES_FILE
from torchrl_bldg.harness import run_cli

ROOT = Path(__file__).resolve().parents[1]


def tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (``folder`` itself included in the names) with its bytes."""
    return {str(p.relative_to(folder.parent)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


def cli(capsys, main, *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    rc = run_main(main, list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


# ============================================================================ recipes/evaluate.py
@pytest.fixture(scope="module")
def recipe():
    spec = importlib.util.spec_from_file_location("evaluate_recipe_safety", ROOT / "recipes" / "evaluate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def evaluate(recipe, *argv: str) -> int:
    return run_cli(recipe.main, recipe.DEFAULT_CONFIG, recipe.__doc__, argv=list(argv))


def base_args(out: Path, run_name: str) -> list[str]:
    return [
        "controllers=[rule-based]",
        "cases.days=[[8,2]]",
        "plant=rom",
        f"output_dir={out}",
        f"run_name={run_name}",
        "backend.num_workers=1",
        "tracking.enabled=false",
        f"tracking.tracking_uri=sqlite:///{out / 'mlflow.db'}",
        "--no-progress",
    ]


@pytest.fixture(scope="module")
def finished(recipe, tmp_path_factory) -> Path:
    """A real finished evaluation (rule-based, one day with and without DR, on the ROM)."""
    out = tmp_path_factory.mktemp("evaluations")
    assert evaluate(recipe, *base_args(out, "done")) == 0
    return out / "done"


def test_an_evaluation_folder_carries_the_marker(finished):
    assert json.loads((finished / MARKER_FILE).read_text())["written_by"] == "recipes/evaluate.py"


def test_force_refuses_a_folder_the_evaluation_did_not_write(recipe, tmp_path, capsys):
    """A dataset folder with the user's notes at <output_dir>/<run_name>: refused with force=true."""
    data = tmp_path / "out" / "data"
    data.mkdir(parents=True)
    (data / "dataset.json").write_text("{}")
    (data / "notes.md").write_text("my notes")
    before = tree(tmp_path)
    capsys.readouterr()
    assert evaluate(recipe, *base_args(tmp_path / "out", "data"), "force=true") == 2
    line = one_line(capsys.readouterr().err)
    assert str(data) in line and "dataset.json" in line and "notes.md" in line and "force=true" in line, line
    assert tree(tmp_path) == before


def test_force_refuses_an_evaluation_folder_holding_the_users_files(recipe, finished, tmp_path, capsys):
    ev = tmp_path / "out" / "ev"
    shutil.copytree(finished, ev)
    (ev / "notes.md").write_text("why I ran this")
    before = tree(tmp_path)
    capsys.readouterr()
    assert evaluate(recipe, *base_args(tmp_path / "out", "ev"), "force=true") == 2
    line = one_line(capsys.readouterr().err)
    assert str(ev) in line and "notes.md" in line and "table_iii.csv" not in line, line
    assert tree(tmp_path) == before


def test_force_replaces_an_evaluation_folder_old_or_new(recipe, finished, tmp_path):
    """Its own folder (marker) and an old one (no marker: config.yaml + controllers.json) are replaced."""
    for name, old in (("new", False), ("old", True)):
        ev = tmp_path / "out" / name
        shutil.copytree(finished, ev)
        if old:
            (ev / MARKER_FILE).unlink()
        (ev / "kpis.md").write_text("stale")
        assert evaluate(recipe, *base_args(tmp_path / "out", name), "force=true") == 0
        assert (ev / "kpis.md").read_text() != "stale" and (ev / MARKER_FILE).is_file()


def test_resume_of_a_finished_evaluation_changes_nothing(recipe, finished, tmp_path, capsys):
    ev = tmp_path / "moved" / "done"  # resumed where it is (its config names the original folder)
    shutil.copytree(finished, ev)
    before, original = tree(tmp_path), tree(finished)
    capsys.readouterr()
    assert evaluate(recipe, "--resume", str(ev), "--no-progress") == 0
    out = capsys.readouterr().out
    assert f"{ev}: the evaluation already finished" in out and "nothing to do" in out, out
    assert tree(tmp_path) == before and tree(finished) == original
    # a setting that changes the results cannot come with --resume: one line, nothing changed
    assert evaluate(recipe, "--resume", str(ev), "controllers=[mpc-rom]") == 2
    line = one_line(capsys.readouterr().err)
    assert "--resume" in line and "controllers" in line and "run_name" in line, line
    assert tree(tmp_path) == before


def test_resume_of_a_cut_evaluation_runs_it_again_in_its_folder(recipe, finished, tmp_path, capsys):
    ev = tmp_path / "cut"
    shutil.copytree(finished, ev)
    for p in ev.iterdir():  # what a run cut before its results leaves
        if p.name not in ("config.yaml", "controllers.json", "tracking", MARKER_FILE):
            p.unlink()
    capsys.readouterr()
    assert evaluate(recipe, "--resume", str(ev), "--no-progress") == 0
    assert "keeps no partial results" in capsys.readouterr().out
    res = json.loads((ev / "results.json").read_text())
    assert "wall_time_s" in res and res["rom"] == json.loads((finished / "results.json").read_text())["rom"]


def test_resume_refuses_a_folder_that_is_no_evaluation(recipe, finished, tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(finished / "config.yaml", run / "config.yaml")
    (run / "notes.md").write_text("x")
    before = tree(tmp_path)
    capsys.readouterr()
    assert evaluate(recipe, "--resume", str(run), "tracking.enabled=false") == 2
    line = one_line(capsys.readouterr().err)
    assert str(run) in line and "not an evaluation" in line, line
    assert tree(tmp_path) == before


# ============================================================================ analysis.merge_eval --force
@pytest.fixture
def two(tmp_path):
    return eval_folder(tmp_path / "A", ["RL-PPO"], "run-a"), eval_folder(tmp_path / "C", ["MPC-LIN"], "run-c")


def test_merge_force_refuses_a_folder_it_did_not_write(two, tmp_path, capsys):
    a, c = two
    data = tmp_path / "data"
    data.mkdir()
    (data / "dataset.json").write_text("{}")
    (data / "notes.md").write_text("my notes")
    before = snapshot(tmp_path)
    rc, out, err = cli(capsys, merge_eval.main, str(a), str(c), "--out", str(data), "--force")
    line = one_line(err)
    assert rc == 2 and out == "" and str(data) in line and "dataset.json" in line and "notes.md" in line, line
    assert snapshot(tmp_path) == before
    # the user's file inside a merged folder is kept too
    merged = tmp_path / "merged"
    assert merge_eval.main([str(a), str(c), "--out", str(merged)]) == 0
    assert json.loads((merged / MARKER_FILE).read_text())["written_by"] == "analysis.merge_eval"
    (merged / "notes.md").write_text("keep me")
    before = snapshot(tmp_path)
    rc, _, err = cli(capsys, merge_eval.main, str(a), str(c), "--out", str(merged), "--force")
    line = one_line(err)
    assert rc == 2 and "notes.md" in line and "results.json" not in line, line
    assert snapshot(tmp_path) == before
    (merged / "notes.md").unlink()
    assert merge_eval.main([str(a), str(c), "--out", str(merged), "--force"]) == 0


# ============================================================================ a truncated traces.csv.gz
def truncate(folder: Path) -> Path:
    p = folder / TRACES_FILE
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(EOFError):  # what pandas meets in it
        gzip.decompress(p.read_bytes())
    return p


def test_merge_names_a_truncated_trace_file_and_leaves_nothing(two, tmp_path, capsys):
    a, c = two
    bad = truncate(c)
    before = snapshot(tmp_path)
    rc, out, err = cli(capsys, merge_eval.main, str(a), str(c), "--out", str(tmp_path / "sub" / "m"))
    line = one_line(err)
    assert rc == 2 and line.startswith(f"error: {bad}: "), line
    assert snapshot(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["A", "C"]


def test_report_names_a_truncated_trace_file_and_leaves_no_out_folder(two, tmp_path, capsys):
    a, _ = two
    bad = truncate(a)
    out = tmp_path / "report"
    rc, _, err = cli(capsys, report.main, "--eval", str(a), "--no-figures", "--out", str(out))
    line = one_line(err)
    assert rc == 2 and line.startswith(f"error: {bad}: "), line
    assert not out.exists()


# ============================================================================ analysis.readme_tables
def test_readme_tables_refuses_a_named_input_that_does_not_exist(tmp_path, capsys):
    readme = tmp_path / "RESULTS.md"
    readme.write_text("<!-- BEGIN generated:table_iii_rom -->\nmeasured\n<!-- END generated:table_iii_rom -->\n")
    before = snapshot(tmp_path)
    for args, named in (
        (["--analysis", str(tmp_path / "nope" / "results.json")], "--analysis"),
        (["--results", str(tmp_path / "no-benchmarks")], "--results"),
    ):
        rc, out, err = cli(capsys, readme_tables.main, "--readme", str(readme), *args)
        line = one_line(err)
        assert rc == 2 and named in line and args[1] in line, line
        assert snapshot(tmp_path) == before
    # the real entry point too (exit status of the module)
    proc = subprocess.run(
        [sys.executable, "-m", "analysis.readme_tables", "--readme", str(readme)]
        + ["--analysis", str(tmp_path / "missing.json")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and one_line(proc.stderr) and snapshot(tmp_path) == before
