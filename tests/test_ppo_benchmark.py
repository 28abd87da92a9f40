"""Smoke test of benchmarks/ppo_throughput.py: its --quick path at toy sizes (the real run is manual)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "ppo_throughput.py"
# --quick with smaller overrides: 4 envs × 32 steps = 128 frames/batch, 2 epochs of 2 minibatches
ARGS = ["--quick", "--num-envs", "4", "--steps", "32", "--epochs", "2", "--minibatch", "64", "--iters", "1"]


def _load():
    spec = importlib.util.spec_from_file_location("ppo_throughput", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _sb3_importable() -> bool:
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        return False
    return True


def test_quick_benchmark_trains_both_sides_on_equal_frames(capsys, tmp_path):
    have_sb3 = _sb3_importable()
    out = tmp_path / "ppo.json"
    result = _load().main(ARGS + ["--out", str(out)] + ([] if have_sb3 else ["--no-sb3"]))
    lines = capsys.readouterr().out.strip().splitlines()
    assert json.loads(lines[-1]) == result == json.loads(out.read_text())
    assert {"frames_per_s", "sb3_frames_per_s", "ratio_vs_sb3", "config", "loadavg_start", "torch"} <= set(result)
    c = result["config"]
    assert (c["num_envs"], c["steps"], c["frames_per_batch"], c["iters"], c["quick"]) == (4, 32, 128, 1, True)
    frames = (c["iters"] + 1) * c["frames_per_batch"]  # warm-up + timed iterations
    steps = (c["iters"] + 1) * c["epochs"] * math.ceil(c["frames_per_batch"] / c["minibatch"])
    a = result["torchrl_bldg"]
    assert a["frames_trained"] == frames and a["gradient_steps"] == steps and a["timed_iterations"] == 1
    assert a["frames_per_s"] > 0 and a["collect_frames_per_s"] > a["frames_per_s"] < a["update_frames_per_s"]
    if not have_sb3:
        assert result["sb3"] is None and result["ratio_vs_sb3"] is None
        pytest.skip(
            "stable_baselines3 is not importable (pip install -e '.[bench]'): only the project's side was checked"
        )
    b = result["sb3"]
    # both sides collected and trained on the same frames with the same number of gradient steps
    assert b["frames_trained"] == a["frames_trained"] and b["gradient_steps"] == a["gradient_steps"]
    assert result["ratio_vs_sb3"] == pytest.approx(a["frames_per_s"] / b["frames_per_s"])
    assert result["ratio_vs_sb3_cpu"] == pytest.approx(a["frames_per_s_cpu"] / b["frames_per_s_cpu"])
    assert any(line.startswith("ratio") for line in lines[:-1])
