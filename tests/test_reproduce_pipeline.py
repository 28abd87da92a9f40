"""The `make reproduce` pipeline's control flow (Makefile `define pipeline`), run by `make` with
a stand-in interpreter: a failed stage, in the foreground or in the background evaluation, stops
the job with a non-zero exit status, and a foreground failure stops the background run too."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FAKE_PY = r"""#!/bin/bash
echo "fake: $*" >> "$CALLS"
if [[ "$*" == *"run_name=t-slow"* ]]; then
  echo $$ > "$SLOW_PID"; sleep "$SLOW_S"; [ -n "$FAIL_SLOW" ] && exit 3; echo slow-done; exit 0
fi
if [[ -n "$FAIL_FG" && "$*" == *"$FAIL_FG"* ]]; then exit 4; fi
sleep 0.2
"""
TARGET = "pipetest: P_RUN = t\npipetest:\n\t$(pipeline)\n\t@echo PIPELINE-OK\n"

pytestmark = pytest.mark.skipif(
    shutil.which("make") is None or shutil.which("bash") is None, reason="needs make and bash"
)


def run_pipeline(tmp_path: Path, **env) -> tuple[subprocess.CompletedProcess, list[str]]:
    py = tmp_path / "fakepy"
    py.write_text(FAKE_PY)
    py.chmod(0o755)
    (tmp_path / "t.mk").write_text(TARGET)
    calls = tmp_path / "calls.txt"
    parent = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}  # under `make test`
    e = {
        **parent,
        "CALLS": str(calls),
        "SLOW_PID": str(tmp_path / "slow.pid"),
        "SLOW_S": "0.1",
        "SEEDS": "0",
        "FAIL_SLOW": "",
        "FAIL_FG": "",
        **env,
    }
    p = subprocess.run(
        ["make", "-s", "-f", str(ROOT / "Makefile"), "-f", "t.mk", "pipetest", f"PY={py}"],
        cwd=tmp_path,
        env=e,
        capture_output=True,
        text=True,
        timeout=120,
    )
    return p, calls.read_text().splitlines() if calls.is_file() else []


def stages(calls: list[str]) -> list[str]:
    return [c.split()[1] for c in calls if "run_name=t-slow" not in c]


def test_all_stages_run_in_order_and_the_runs_are_merged(tmp_path):
    p, calls = run_pipeline(tmp_path)
    assert p.returncode == 0 and "PIPELINE-OK" in p.stdout, p.stderr[-2000:]
    per_seed = ["recipes/two_stage.py", "recipes/dpc.py", "recipes/dpc.py", "recipes/plant_refine.py"]
    # the learners + classical; MPC on the refit ROM; the refit policy on its own ROM
    evals = ["recipes/evaluate.py"] * 3
    ablations = ["recipes/es.py"] * 3 + ["recipes/ppo.py"] * 4  # ESFT_LRS, SCRATCH_ENVS: one run each
    assert stages(calls) == [*per_seed, *ablations, "-m", *evals, "-m"]
    refit, own = calls[-3], calls[-2]
    assert "env.dataset=outputs/plant_refine/t-refine-s0/round1/data" in refit and "plant=energyplus" in refit
    assert 'controllers=["MPC-ROM (refit 1)=mpc-rom"]' in refit  # REFIT_MPC default
    assert (
        "run_name=t-own-refit1-s0 " in own
        and "plant=rom env.dataset=outputs/plant_refine/t-refine-s0/round1/data" in own
    )
    assert 'controllers=["ES→DPC (refit 1)#s0=outputs/plant_refine/t-refine-s0/round1/dpc/policy_best"]' in own
    assert (tmp_path / "outputs/evaluate/t-own-rom.txt").read_text().split() == ["outputs/evaluate/t-own-refit1-s0"]
    merge = "analysis.merge_eval outputs/evaluate/t outputs/evaluate/t-slow outputs/evaluate/t-refit"
    assert f"{merge} --out outputs/evaluate/t-all" in calls[-1]
    assert "slow-done" in p.stdout  # the background run's log tail


def test_each_seed_trains_its_own_runs_from_its_own_es_policy(tmp_path):
    p, calls = run_pipeline(tmp_path, SEEDS="3 5")
    assert p.returncode == 0, p.stderr[-2000:]
    train = [c for c in calls if c.split()[1] in ("recipes/two_stage.py", "recipes/dpc.py", "recipes/plant_refine.py")]
    assert len(train) == 8
    for s, group in zip((3, 5), (train[:4], train[4:])):
        assert all(f"seed={s} " in c and f"-s{s} " in c for c in group)
        assert all(f"init_policy=outputs/two_stage/t-s{s}/es/policy_best" in c for c in group[1:3])
        assert "task.rom_ensemble=dataset" in group[2]
        assert f"init_policy=outputs/dpc/t-dpc-s{s}/policy_best" in group[3]
    # the ablations run once, from the first seed; the evaluation lists every seed's policies
    esft = [c for c in calls if c.split()[1] == "recipes/es.py"]
    assert [c.split("es.lr=")[1].split()[0] for c in esft] == ["5e-6", "1e-5", "1e-6"]
    assert all("seed=3 " in c and "init_policy=outputs/two_stage/t-s3/es/policy_best" in c for c in esft)
    (listing,) = [c for c in calls if "torchrl_bldg.harness.policies" in c]
    assert listing.endswith("--seeds 3 5 --with mpc-rom rule-based")
    assert "RL-PPO=outputs/two_stage/t-s{seed}/ppo" in listing and "ES→DPC (refit 1)=" in listing


def test_a_failed_background_evaluation_stops_the_job_early(tmp_path):
    p, calls = run_pipeline(tmp_path, FAIL_SLOW="1")
    assert p.returncode != 0 and "PIPELINE-OK" not in p.stdout
    assert "the evaluation of [mpc-lin,oracle,mpc-rom-of,mpc-rom-of-persistence] failed (exit 3)" in p.stderr
    assert "recipes/evaluate.py" not in stages(calls), "stopped after a training stage, not at the end"


def test_a_failed_foreground_stage_stops_the_job_and_the_background_run(tmp_path):
    p, calls = run_pipeline(tmp_path, FAIL_FG="recipes/dpc.py", SLOW_S="60")
    assert p.returncode != 0 and "PIPELINE-OK" not in p.stdout
    assert stages(calls) == ["recipes/two_stage.py", "recipes/dpc.py"]
    pid = int((tmp_path / "slow.pid").read_text())
    t0 = time.time()
    while time.time() - t0 < 10:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail("the background evaluation still runs after the job stopped")


def test_compute_curve_runs_budgets_and_snapshots(tmp_path):
    """`make compute-curve-runs`: each learner's run is max(CURVE_FRACTIONS) x its stage's default
    budget with a snapshot at every fraction, the warm-started ones start from the ES run's 1x; a
    completed run is kept, a cut one (checkpoints, no completed summary) resumed."""
    py = tmp_path / "fakepy"
    py.write_text('#!/bin/bash\necho "fake: $*" >> "$CALLS"\n')
    py.chmod(0o755)
    calls, curve = tmp_path / "calls.txt", tmp_path / "curve"
    (curve / "es683-s1").mkdir(parents=True)
    (curve / "es683-s1" / "summary.json").write_text('{\n "stopped": "completed"\n}')
    (curve / "dpc-s1" / "checkpoints").mkdir(parents=True)
    parent = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}
    # -o install: the set-up prerequisite is not remade
    args = ["make", "-s", "-f", str(ROOT / "Makefile"), "compute-curve-runs", f"PY={py}", "CURVE_SEEDS=0 1"]
    args += [f"CURVE={curve}", "CURVE_FRACTIONS=0.5 1 2", "CURVE_LEARNERS=es es683 ppo dpc", "-o", "install"]
    p = subprocess.run(args, cwd=ROOT, env={**parent, "CALLS": str(calls)}, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    lines = calls.read_text().splitlines()
    names = [ln.split("run_name=")[1].split()[0] for ln in lines]
    assert names == ["es-s0", "es683-s0", "ppo-s0", "dpc-s0", "es-s1", "ppo-s1", "dpc-s1"]  # es683-s1 kept
    es, es683, ppo, dpc = lines[:4]
    assert "train.generations=300 " in es and "train.snapshot_env_steps=[5529600,11059200,22118400]" in es
    assert "es.population_size=683 train.generations=57 " in es683  # ceil(150 * 128 * 2 / 683)
    assert "train.total_env_steps=11200000 " in ppo and "[2800000,5600000,11200000]" in ppo
    assert "dpc.steps=800 " in dpc and "[7372800,14745600,29491200]" in dpc
    for ln in (ppo, dpc):
        assert f"init_policy={curve}/es-s0/snapshots/steps11059200" in ln
    assert "--resume" not in " ".join(lines[:6]) and f"--resume {curve}/dpc-s1 " in lines[6]
    assert "seed=1" in lines[4] and "tracking.register_name=null" in lines[4]
    assert f"{curve}/es683-s1 completed, kept" in p.stdout + p.stderr


def test_seed_jobs_train_seeds_side_by_side_each_in_its_order(tmp_path):
    p, calls = run_pipeline(tmp_path, SEEDS="3 5 7", SEED_JOBS="2", POLL_S="0.1")
    assert p.returncode == 0 and "PIPELINE-OK" in p.stdout, p.stderr[-2000:]
    train = [c for c in calls if c.split()[1] in ("recipes/two_stage.py", "recipes/dpc.py", "recipes/plant_refine.py")]
    assert len(train) == 12
    order = ["recipes/two_stage.py", "recipes/dpc.py", "recipes/dpc.py", "recipes/plant_refine.py"]
    for s in (3, 5, 7):
        mine = [c for c in train if f"seed={s} " in c]
        assert [c.split()[1] for c in mine] == order and "task.rom_ensemble=dataset" in mine[2]
        assert f"run_name=t-refine-s{s} " in (tmp_path / f"outputs/evaluate/t-train-s{s}.log").read_text()  # its trace
    first = [c.split()[1] for c in calls].index
    last = {s: calls.index([c for c in train if f"seed={s} " in c][-1]) for s in (3, 5, 7)}
    # seed 5 starts before seed 3 is done; the ablations (from seed 3's ES policy) are one more job in
    # the queue: after seed 3, beside seed 7; the evaluation waits for every job
    assert calls.index(next(c for c in train if "seed=5 " in c)) < last[3]
    ablations = [c for c in calls if c.split()[1] in ("recipes/es.py", "recipes/ppo.py")]
    assert len(ablations) == 7 and all("seed=3 " in c for c in ablations)
    assert "init_policy=outputs/two_stage/t-s3/es/policy_best" in ablations[0]
    assert last[3] < first("recipes/es.py") < last[7]
    assert "run_name=t-scratch512 " in (tmp_path / "outputs/evaluate/t-ablations.log").read_text()
    evaluation = calls.index(next(c for c in calls if c.split()[1] == "recipes/evaluate.py" and "t-slow" not in c))
    assert evaluation > max(calls.index(c) for c in train + ablations)


def test_a_failed_seed_job_stops_the_job(tmp_path):
    p, calls = run_pipeline(tmp_path, SEEDS="3 5", SEED_JOBS="2", POLL_S="0.1", FAIL_FG="run_name=t-dpcens-s5")
    assert p.returncode != 0 and "PIPELINE-OK" not in p.stdout
    assert "the training of seed 5 failed (exit 4), log outputs/evaluate/t-train-s5.log" in p.stderr
    assert not any(c.split()[1] in ("recipes/es.py", "recipes/evaluate.py") for c in calls if "t-slow" not in c)
    assert not any("run_name=t-refine-s5" in c for c in calls)


def test_a_rerun_keeps_finished_stages_and_resumes_a_cut_one(tmp_path):
    done = '{\n "stopped": "completed"\n}'
    for d in ("outputs/two_stage/t-s0", "outputs/dpc/t-dpcens-s0", "outputs/es/t-esft1e-5"):
        (tmp_path / d).mkdir(parents=True)
        (tmp_path / d / "summary.json").write_text(done)
    (tmp_path / "outputs/dpc/t-dpc-s0").mkdir(parents=True)
    (tmp_path / "outputs/dpc/t-dpc-s0/config.yaml").write_text("seed: 0\n")  # cut: no finished summary
    (tmp_path / "outputs/evaluate/t-slow").mkdir(parents=True)
    (tmp_path / "outputs/evaluate/t-slow/results.json").write_text('{"wall_time_s": 1.0}')
    p, calls = run_pipeline(tmp_path)
    assert p.returncode == 0 and "PIPELINE-OK" in p.stdout, p.stderr[-2000:]
    assert not any("run_name=t-slow" in c for c in calls), "a finished background evaluation is not rerun"
    names = [c.split("run_name=")[1].split()[0] for c in calls if "run_name=" in c]
    assert "t-s0" not in names and "t-dpcens-s0" not in names and "t-esft1e-5" not in names
    (dpc,) = [c for c in calls if "run_name=t-dpc-s0" in c]
    assert dpc.split()[1:4] == ["recipes/dpc.py", "--resume", "outputs/dpc/t-dpc-s0"]
    assert "outputs/dpc/t-dpc-s0 was cut, resuming it" in p.stdout
    assert all("force=true" in c for c in calls if c.split()[1] == "recipes/evaluate.py")
