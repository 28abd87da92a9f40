"""analysis.merge_eval's output folder: an existing non-empty folder is refused (one line, exit 2)
unless --force, which replaces it only after the merge succeeded; an input is never the output.
Small synthetic evaluation folders (the layout of torchrl_bldg/evaluation/outputs.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from analysis.merge_eval import main, merge
from torchrl_bldg.cli import run_main
from torchrl_bldg.evaluation.outputs import ID_COLUMNS, TRACE_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
CASES = [{"case": "08-02_noDR", "month": 8, "day": 2, "dr": None}]


def eval_folder(folder: Path, controllers: list[str], run_id: str, extra: dict[str, str] | None = None) -> Path:
    """A minimal evaluation run folder with these controllers on the ROM plant (one case)."""
    folder.mkdir(parents=True)
    t3 = pd.DataFrame(
        {
            "plant": "rom",
            "controller": controllers,
            "non_dr": [10.0 + i for i in range(len(controllers))],
            "dr": float("nan"),
        }
    )
    t3.to_csv(folder / "table_iii.csv", index=False)
    t3[["plant", "controller"]].assign(energy_kwh=1.0).to_csv(folder / "kpis.csv", index=False)
    rows = []
    for ctl in controllers:
        for step in range(2):
            row = {c: 0.0 for c in TRACE_COLUMNS}
            row.update(plant="rom", controller=ctl, case="08-02_noDR", month=8, day=2, has_dr=0, step=step)
            rows.append(row)
    pd.DataFrame(rows, columns=list(ID_COLUMNS) + list(TRACE_COLUMNS)).to_csv(folder / "traces.csv.gz", index=False)
    (folder / "cases.json").write_text(json.dumps(CASES))
    (folder / "controllers.json").write_text(json.dumps({c: {"spec": c} for c in controllers}))
    res = {
        "rom": {c: {"non_dr": 10.0 + i, "dr": None} for i, c in enumerate(controllers)},
        "runs": {"evaluate": run_id},
        "wall_time_s": 1.0,
    }
    (folder / "results.json").write_text(json.dumps(res))
    for name, text in (extra or {}).items():
        p = folder / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    return folder


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def run_cli(*args: str) -> subprocess.CompletedProcess:
    """``python -m analysis.merge_eval …`` (a subprocess: the real entry point)."""
    return subprocess.run(
        [sys.executable, "-m", "analysis.merge_eval", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )


def cli(capsys, *args: str) -> subprocess.CompletedProcess:
    """The same entry point in this process (what ``__main__`` runs: ``run_main(main)``)."""
    capsys.readouterr()
    rc = run_main(main, list(args))
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, rc, out.out, out.err)


@pytest.fixture
def folders(tmp_path):
    a = eval_folder(tmp_path / "A", ["RL-PPO", "rule-based"], "run-a")
    c = eval_folder(tmp_path / "C", ["MPC-LIN"], "run-c")
    # B: another evaluation run, with its own config and tracking record
    b = eval_folder(
        tmp_path / "B",
        ["oracle"],
        "run-b",
        {"config.yaml": "run_name: B\n", "tracking/run.json": '{"run_id": "run-b"}'},
    )
    return a, b, c


def test_existing_evaluation_folder_is_refused_and_left_untouched(folders):
    a, b, c = folders
    before = snapshot(b)
    with pytest.raises(
        ValueError, match=r"exists and is not empty \(.*config\.yaml.*\): choose a new folder, or pass --force"
    ):
        merge([a, c], b)
    assert snapshot(b) == before
    proc = run_cli(str(a), str(c), "--out", str(b))
    assert proc.returncode == 2, proc
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --out ") and "--force" in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert snapshot(b) == before
    # a file in the way, and an empty folder (fine: nothing to lose)
    (b.parent / "file").write_text("x")
    with pytest.raises(ValueError, match="exists and is not a folder"):
        merge([a, c], b.parent / "file", force=True)
    (b.parent / "empty").mkdir()
    merge([a, c], b.parent / "empty")
    assert json.loads((b.parent / "empty" / "results.json").read_text())["runs"]["evaluate"] == ["run-a", "run-c"]


def test_force_replaces_the_folder_after_a_successful_merge(folders):
    a, b, c = folders
    assert main([str(a), str(c), "--out", str(b), "--force"]) == 0
    res = json.loads((b / "results.json").read_text())
    assert res["runs"]["evaluate"] == ["run-a", "run-c"] and set(res["rom"]) == {"RL-PPO", "rule-based", "MPC-LIN"}
    # nothing of the replaced run is left to describe a different run, and no temporary folder remains
    assert not (b / "config.yaml").exists() and not (b / "tracking").exists()
    assert sorted(p.name for p in b.parent.iterdir()) == ["A", "B", "C"]


def test_failed_merge_never_leaves_the_output_half_written(folders, monkeypatch, capsys):
    a, b, c = folders
    before = snapshot(b)
    import analysis.merge_eval as me

    real = me.write_results_json

    def fail_late(path, data):  # everything else is written by then
        real(path, data)
        raise OSError("disk full")

    monkeypatch.setattr(me, "write_results_json", fail_late)
    with pytest.raises(OSError, match="disk full"):
        merge([a, c], b, force=True)
    assert snapshot(b) == before
    with pytest.raises(OSError, match="disk full"):
        merge([a, c], b.parent / "new")
    assert not (b.parent / "new").exists()
    assert sorted(p.name for p in b.parent.iterdir()) == ["A", "B", "C"]  # temporary folders removed
    monkeypatch.setattr(me, "write_results_json", real)
    # a merge that fails its checks (cases differ) leaves B as it was, with --force too
    cases = json.loads((c / "cases.json").read_text())
    cases[0]["day"] = 3
    (c / "cases.json").write_text(json.dumps(cases))
    proc = cli(capsys, str(a), str(c), "--out", str(b), "--force")
    assert proc.returncode == 2 and "cases differ" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, (
        proc.stderr
    )
    assert snapshot(b) == before


def test_an_input_is_never_the_output(folders, capsys):
    a, _, c = folders
    before = snapshot(a)
    for force in (False, True):
        with pytest.raises(ValueError, match="is one of the inputs"):
            merge([a, c], a, force=force)
        with pytest.raises(ValueError, match="is one of the inputs"):
            merge([a, c], a / ".." / "A", force=force)
        with pytest.raises(ValueError, match="contains the input"):
            merge([a, c], a.parent, force=force)
    proc = cli(capsys, str(a), str(c), "--out", str(a), "--force")
    assert proc.returncode == 2 and proc.stderr.startswith("error: --out ") and "is one of the inputs" in proc.stderr
    assert snapshot(a) == before


def test_cli_errors_are_one_line(tmp_path, folders, capsys, monkeypatch):
    a, _, c = folders
    proc = cli(capsys, str(a), str(tmp_path / "missing"), "--out", str(tmp_path / "m"))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: ") and "not a folder" in proc.stderr
    proc = cli(capsys, str(a), "--out")  # bad arguments
    assert (
        proc.returncode == 2
        and proc.stderr.count("\n") == 1
        and proc.stderr.startswith("error: python -m analysis.merge_eval: ")
    )
    for debug_args, env in ((["--debug"], None), ([], "1")):
        if env:
            monkeypatch.setenv("TORCHRL_BLDG_DEBUG", env)
        proc = cli(capsys, str(a), str(tmp_path / "missing"), "--out", str(tmp_path / "m"), *debug_args)
        assert proc.returncode == 2 and "Traceback (most recent call last)" in proc.stderr
        assert proc.stderr.strip().splitlines()[-1].startswith("error: ")
    assert cli(capsys, str(a), str(c), "--out", str(tmp_path / "m")).returncode == 0
    assert (tmp_path / "m" / "results.json").is_file()
