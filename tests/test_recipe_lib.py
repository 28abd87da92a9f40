"""The recipe library every recipe builds on: RecipeRun (nothing written before start(), checkpoints
with the policy, resume fallback, frozen keys on resume, a finished run left alone, SIGTERM → 143 /
Ctrl-C → 130), the Hydra config layer (strict keys with suggestions, typed values, range checks
in the schemas, sweeps, --help), and the shared validation protocol."""

from __future__ import annotations

import json
import os
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import torch
import yaml

from torchrl_bldg.harness import (
    ConfigError,
    RecipeConfig,
    RecipeRun,
    TrackingConfig,
    TrainConfig,
    load_config,
    sweep_jobs,
)
from torchrl_bldg.harness.config import suggest
from torchrl_bldg.harness.help import help_text
from torchrl_bldg.modules import PolicyMLP
from torchrl_bldg.tracking import load_policy
from torchrl_bldg.tracking.checkpoint import checksum_path

ROOT = Path(__file__).resolve().parents[1]
ES_YAML = ROOT / "recipes" / "configs" / "es.yaml"
sys.path.insert(0, str(ROOT / "recipes"))
import es  # noqa: E402,F401  (registers es_schema)


@dataclass
class Toy(RecipeConfig):
    hidden: list[int] = field(default_factory=lambda: [8])
    train: TrainConfig = field(
        default_factory=lambda: TrainConfig(keep_checkpoints=2, checkpoint_every=1, eval_every=1)
    )
    tracking: TrackingConfig = field(default_factory=lambda: TrackingConfig(enabled=False))


def toy(tmp_path, **kw) -> Toy:
    return Toy(run_name="r", output_dir=str(tmp_path / "out"), **kw)


# ============================================================================ RecipeRun
def test_nothing_is_written_before_start(tmp_path):
    with pytest.raises(RuntimeError, match="model building failed"):
        with RecipeRun("toy", toy(tmp_path)):
            raise RuntimeError("model building failed")  # e.g. a bad init_policy
    assert not (tmp_path / "out").exists()


def test_run_folder_layout_checkpoint_policy_and_summary(tmp_path):
    pol = PolicyMLP(hidden=(8,), seed=0)
    with RecipeRun("toy", toy(tmp_path), ckpt_format="toy/1") as run:
        run.start(3, policy=pol, state=lambda: {"x": torch.tensor(run.iteration)})
        assert run.dir == tmp_path / "out" / "r" and (run.dir / "config.yaml").exists() and not run.resumed
        for _ in run.iterations(progress=False):
            run.env_steps += 10
        run.save_policy(pol, "policy_best", meta={"step": 3})
        s = run.finish({"step": 3})
    assert sorted(p.name for p in (run.dir / "checkpoints").iterdir()) == [
        "ckpt_000002.pt",
        "ckpt_000002.pt.sha256",
        "ckpt_000003.pt",
        "ckpt_000003.pt.sha256",
    ]
    assert s["stopped"] == "completed" and s["exit_code"] == 0
    assert json.loads((run.dir / "summary.json").read_text())["step"] == 3
    x = torch.randn(2, 108)
    assert torch.equal(load_policy(run.dir / "checkpoints" / "ckpt_000003.pt").act(x), pol.act(x))
    assert json.loads((run.dir / "policy_best" / "policy.json").read_text())["meta"]["recipe"] == "toy"
    with pytest.raises(ConfigError, match="already holds checkpoints"):  # a fresh run never mixes into an old folder
        RecipeRun("toy", toy(tmp_path))
    (tmp_path / "out" / "other").mkdir()
    (tmp_path / "out" / "other" / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="is not empty"):
        RecipeRun("toy", Toy(run_name="other", output_dir=str(tmp_path / "out")))


def _two_checkpoints(tmp_path) -> Path:
    with RecipeRun("toy", toy(tmp_path), ckpt_format="toy/1") as run:
        run.start(2, state=lambda: {"x": torch.tensor(run.iteration)})
        for _ in run.iterations(progress=False):
            pass
        run.end()
    return run.dir


def test_resume_uses_the_newest_valid_checkpoint_and_says_so(tmp_path):
    d = _two_checkpoints(tmp_path)
    newest = d / "checkpoints" / "ckpt_000002.pt"
    newest.write_bytes(newest.read_bytes()[:-10])  # truncated
    with pytest.warns(UserWarning, match=r"skipping unreadable checkpoint ckpt_000002\.pt.*SHA-256 mismatch"):
        r2 = RecipeRun("toy", toy(tmp_path), run_dir=d, resume=True, ckpt_format="toy/1")
    assert int(r2.state["x"]) == 1 and r2.resumed_from.name == "ckpt_000001.pt" and r2.iteration == 1
    with pytest.raises(Exception, match="format 'toy/1', this recipe writes 'other/1'"):
        RecipeRun("toy", toy(tmp_path), run_dir=d, resume=True, ckpt_format="other/1")
    checksum_path(d / "checkpoints" / "ckpt_000001.pt").unlink()
    with (
        pytest.warns(UserWarning),
        pytest.raises(FileNotFoundError, match=r"no valid checkpoint .*\(2 found, none verifies\)"),
    ):
        RecipeRun("toy", toy(tmp_path), run_dir=d, resume=True)


def test_resume_refuses_a_changed_model_and_writes_nothing(tmp_path):
    """An override that changes the model (or the data, or the algorithm) is refused with one line
    naming the key, before config.yaml is touched; train.* may change."""
    d = _two_checkpoints(tmp_path)
    before = (d / "config.yaml").read_text()
    with pytest.raises(
        ConfigError, match=r"--resume: hidden cannot change in a resumed run \(was \[8\], now \[32, 32\]\)"
    ):
        RecipeRun("toy", toy(tmp_path, hidden=[32, 32]), run_dir=d, resume=True, ckpt_format="toy/1")
    assert (d / "config.yaml").read_text() == before
    RecipeRun(
        "toy",
        Toy(run_name="r", output_dir=str(tmp_path / "out"), train=TrainConfig(max_wall_time_s=5.0)),
        run_dir=d,
        resume=True,
        ckpt_format="toy/1",
    )


def test_resuming_a_finished_run_does_nothing_unless_the_budget_grows(tmp_path, capsys):
    d = _two_checkpoints(tmp_path)
    before = (d / "summary.json").read_text()
    with RecipeRun("toy", toy(tmp_path), run_dir=d, resume=True, ckpt_format="toy/1") as run:
        assert run.start(2, state=lambda: {}) is None
        assert list(run.iterations(progress=False)) == []
        s = run.end()
    assert s["already_finished"] and s["exit_code"] == 0 and "already finished" in capsys.readouterr().out
    assert (d / "summary.json").read_text() == before
    with RecipeRun("toy", toy(tmp_path), run_dir=d, resume=True, ckpt_format="toy/1") as run:
        run.start(4, state=lambda: {"x": torch.tensor(run.iteration)})
        assert list(run.iterations(progress=False)) == [2, 3]
        s = run.end()
    assert s["iterations"] == 4 and s["stopped"] == "completed"


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signals_set_the_stop_flag_and_the_exit_code(tmp_path, sig, code):
    before = signal.getsignal(sig)
    with RecipeRun("toy", toy(tmp_path), ckpt_format="toy/1") as run:
        run.start(10, state=lambda: {})
        for it in run.iterations(progress=False):
            if it == 1:
                os.kill(os.getpid(), sig)
                assert run.should_stop() and run.stop_requested == signal.Signals(sig).name
        s = run.end()
    assert s["stopped"] == "interrupted" and s["exit_code"] == code and s["iterations"] == 2
    assert (run.dir / "checkpoints" / "ckpt_000002.pt").exists(), "the stop checkpoints the iteration boundary"
    assert signal.getsignal(sig) is before
    with RecipeRun("toy", Toy(run_name="r2", output_dir=str(tmp_path / "out")), ckpt_format="toy/1") as run:
        run.start(10, state=lambda: {})
        for it in run.iterations(progress=False):
            os.kill(os.getpid(), sig)
            os.kill(os.getpid(), sig)  # a second signal does not wait for the loop: the iteration is cut
    assert run.summary["stopped"] == "interrupted" and run.summary["exit_code"] == code
    assert not list((run.dir / "checkpoints").glob("*.pt")), "a cut iteration is never checkpointed"


# ============================================================================ config
def test_config_strict_keys_types_and_suggestions():
    cfg = load_config(
        ES_YAML,
        ["es.lr=5e-6", "validation.days=[[7,3],[7,8]]", "init_policy=models:/x@champion", "train.max_wall_time_s=60"],
    )
    assert cfg.es.lr == 5e-6 and cfg.validation.days == [[7, 3], [7, 8]] and cfg.init_policy == "models:/x@champion"
    assert load_config(ES_YAML, ["es.lr=1"]).es.lr == 1.0 and isinstance(load_config(ES_YAML, ["es.lr=1"]).es.lr, float)
    for ov, msg in [
        ("es.lrr=1", "did you mean 'es.lr'"),
        ("lr=1", "did you mean 'es.lr'"),
        ("es.population_size=abc", "expected an integer"),
        ("es.population_size=2.5", "expected an integer"),
        ("policy.hidden=8", "expected a list"),
        ("tracking.enabled=maybe", "expected a boolean"),
        ("es.lr=1e-5,1e-6", "run with -m"),
        ("es.lr=[1,", "cannot parse"),
        ("+extra.key=3", "only key=value overrides"),
        ("es.lr=inf", "es.lr=inf: must be a finite number > 0"),
        ("validation.days=[[7,32]]", "validation.days: \\[7, 32\\] is not a calendar day"),
    ]:
        with pytest.raises(ConfigError, match=msg) as e:
            load_config(ES_YAML, [ov])
        assert "\n" not in str(e.value)
    assert load_config(ES_YAML, ["tracking.register_name=null"]).tracking.register_name is None
    assert suggest("train.generation", ["train.generations", "es.lr"]) == "train.generations"
    saved = yaml.safe_load(yaml.safe_dump(__import__("dataclasses").asdict(load_config(ES_YAML, ["es.lr=5e-6"]))))
    assert (
        load_config(ES_YAML, ["train.generations=7"], saved=saved).es.lr == 5e-6
    )  # --resume: the run's config + overrides


def test_sweeps_and_key_listing():
    assert sweep_jobs(["es.lr=1e-5,5e-6,1e-6", "seed=3"]) == [
        ["es.lr=1e-05", "seed=3"],
        ["es.lr=5e-06", "seed=3"],
        ["es.lr=1e-06", "seed=3"],
    ]
    text = help_text("ES", ES_YAML, "recipes/es.py")
    assert "lr: 0.01" in text and "# Adam step size" in text and "days: [[7, 2]" in text and "es_schema" not in text


# ============================================================================ validation protocol
def test_validation_scores_any_observation_to_action_callable():
    from torchrl_bldg.envs import BuildingEnv
    from torchrl_bldg.evaluation.validation import Validation

    env = BuildingEnv(1, mode="train", seed=0)
    val = Validation(env, days=[(7, 2), (7, 7)], dr_seed=7)
    assert val.n_cases == 4 and int(val.is_dr.sum()) == 2 and val.env_steps == 4 * 288
    pol = PolicyMLP(seed=0)
    m = val.evaluate(pol)  # a module: its deterministic act is used, not forward
    assert m == val.evaluate(pol.act)
    assert set(m) >= {"cost", "cost_dr", "cost_nodr", "discomfort_dr", "energy_nodr", "peak_power", "dr_violation_dr"}
    assert m["cost"] == pytest.approx((m["cost_dr"] + m["cost_nodr"]) / 2)
    # full-off vs full-on airflow: the energy metric orders them as physics says
    off = val.evaluate(lambda obs: torch.full((obs.shape[0], 6), -1.0, dtype=obs.dtype))
    on = val.evaluate(lambda obs: torch.ones(obs.shape[0], 6, dtype=obs.dtype))
    assert on["energy"] > off["energy"]
    rb = val.rule_based()
    assert rb["cost_dr"] > rb["cost_nodr"] > 0  # DR penalties
    assert (
        val.protocol_id()
        == Validation(env, days=[(7, 2), (7, 7)], dr_seed=7).protocol_id()
        != Validation(env, days=[(7, 2)], dr_seed=7).protocol_id()
    )
