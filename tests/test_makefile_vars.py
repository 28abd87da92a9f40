"""The Makefile checks its variables before anything starts (issue 33): `make check-vars`, the
first prerequisite of every target that takes them, refuses a bad value with one line
``make: VAR=value: …`` and a non-zero exit status; `make reproduce` with a bad value stops there,
within seconds, before any install or training (a stand-in interpreter records any call)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
TARGETS = ("reproduce", "reproduce-quick", "compute-curve-runs", "rom-orders", "pretrained")


def make(cwd: Path, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS", "MAKELEVEL")}  # under `make test`
    return subprocess.run(
        ["make", "-s", "-f", str(ROOT / "Makefile"), *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def our_lines(stderr: str) -> list[str]:
    """The check's lines (make's own trailer ``make: *** [...] Error 2`` aside)."""
    return [ln for ln in stderr.splitlines() if not ln.startswith("make: ***")]


BAD = [
    ("RUN=a/b", "RUN=a/b: not a run name"),
    ("RUN=a b", "RUN=a b: not a run name"),
    ("RUN=", "RUN=: not a run name"),
    ("SEEDS=x", "SEEDS=x: expected training seeds"),
    ("SEEDS=", "SEEDS=: expected training seeds"),
    ("SEEDS=0 0", "SEEDS=0 0: seed 0 appears twice"),
    ("SEEDS=*", "SEEDS=*: expected training seeds"),
    ("SEED_JOBS=abc", "SEED_JOBS=abc: expected a positive integer"),
    ("SEED_JOBS=0", "SEED_JOBS=0: expected a positive integer"),
    ("REFINE_ROUNDS=-1", "REFINE_ROUNDS=-1: expected a positive integer"),
    ("REFINE_ROUNDS=0", "REFINE_ROUNDS=0: expected a positive integer"),
    ("POLL_S=soon", "POLL_S=soon: expected a positive number of seconds"),
    ("SCRATCH_BUDGET_S=0", "SCRATCH_BUDGET_S=0: expected a positive number of seconds"),
    ("ESFT_BUDGET_S=-5", "ESFT_BUDGET_S=-5: expected a positive number of seconds"),
    ("SCRATCH_ENVS=1 8", "SCRATCH_ENVS=1 8: expected positive integers separated by commas"),
    ("SCRATCH_ENVS=1,,8", "SCRATCH_ENVS=1,,8: expected positive integers separated by commas"),
    ("ESFT_LRS=5e-6 fast", "ESFT_LRS=5e-6 fast: expected positive numbers"),
    ("SLOW_PLANT=mars", "SLOW_PLANT=mars: expected one of rom, energyplus, both"),
    ("CLASSICAL=mpc-rom rule/based", "CLASSICAL=mpc-rom rule/based: expected names"),
    ("REFIT_MPC=a;b", "REFIT_MPC=a;b: expected names"),
    ("CURVE_RUN=../x", "CURVE_RUN=../x: not a run name"),
    ("CURVE_SEEDS=1 -2", "CURVE_SEEDS=1 -2: expected training seeds"),
    ("CURVE_FRACTIONS=0.25 0", "CURVE_FRACTIONS=0.25 0: expected positive numbers"),
    ("CURVE_LEARNERS=es sac", "CURVE_LEARNERS=es sac: sac is not a learner"),
    ("ORDERS_MPC=", "ORDERS_MPC=: expected names"),
]


@pytest.mark.parametrize("assignment, message", BAD, ids=[b[0] for b in BAD])
def test_check_vars_refuses_a_bad_value_in_one_line(tmp_path, assignment, message):
    p = make(tmp_path, "check-vars", assignment)
    lines = our_lines(p.stderr)
    assert p.returncode != 0 and len(lines) == 1 and lines[0].startswith(f"make: {message}"), p.stderr
    assert p.stdout == "" and list(tmp_path.iterdir()) == []


def test_check_vars_names_every_bad_variable_and_accepts_the_defaults(tmp_path):
    p = make(tmp_path, "check-vars", "RUN=a/b", "SEED_JOBS=abc")
    assert p.returncode != 0 and [ln.split(":")[1] for ln in our_lines(p.stderr)] == [" RUN=a/b", " SEED_JOBS=abc"]
    assert make(tmp_path, "check-vars").returncode == 0
    ok = ["RUN=r-1.x_y", "SEEDS=0 1 2", "SEED_JOBS=2", "REFINE_ROUNDS=2", "POLL_S=0.5", "ESFT_LRS=5e-6 1e-5 .001"]
    ok += ["SCRATCH_ENVS=2,8", "SLOW_PLANT=rom", "CLASSICAL=", "REFIT_MPC=mpc-rom mpc-rom-of", "CURVE_LEARNERS=es dpc"]
    p = make(tmp_path, "check-vars", *ok)
    assert p.returncode == 0 and p.stderr == "", p.stderr


@pytest.mark.parametrize("target", TARGETS)
def test_check_vars_is_the_first_prerequisite(target):
    text = (ROOT / "Makefile").read_text()
    rules = [m.group(1).split() for m in re.finditer(rf"(?m)^{re.escape(target)}:(?![^\n]*=)([^\n]*)$", text)]
    assert rules and rules[0][:1] == ["check-vars"], rules


def test_reproduce_with_a_bad_variable_stops_before_anything(tmp_path):
    calls = tmp_path / "calls.txt"
    py = tmp_path / "fakepy"
    py.write_text(f'#!/bin/bash\necho "$*" >> {calls}\n')
    py.chmod(0o755)
    for target in TARGETS:
        t0 = time.perf_counter()
        p = make(tmp_path, target, f"PY={py}", "RUN=a/b", "SEED_JOBS=abc", "CURVE_LEARNERS=sac", "ORDERS_MPC=")
        assert time.perf_counter() - t0 < 10
        assert p.returncode != 0 and our_lines(p.stderr)[0].startswith("make: RUN=a/b: "), p.stderr
        assert not calls.exists(), calls.read_text()  # no install, no training: the interpreter never ran
        assert sorted(x.name for x in tmp_path.iterdir()) == ["fakepy"]  # no outputs/
