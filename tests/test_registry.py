"""One policy format for every stage (tracking/registry.py) and checksummed files
(tracking/checkpoint.py): corrupted, empty, truncated or mismatched files are refused
with errors that name the file and what differs; champion / last aliases."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from torchrl_bldg.modules import PolicyMLP
from torchrl_bldg.tracking import (
    IntegrityError,
    TrackingRun,
    latest_valid_checkpoint,
    load_checkpoint,
    load_policy,
    policy_spec,
    register_run,
    save_checkpoint,
    save_policy,
)
from torchrl_bldg.tracking.checkpoint import checksum_path, sha256_file


def flip(path: Path, start: int = 200, n: int = 64) -> None:
    data = bytearray(path.read_bytes())
    for i in range(start, min(start + n, len(data))):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


def small_policy(seed: int = 0, **kw) -> PolicyMLP:
    return PolicyMLP(hidden=(16, 8), seed=seed, **kw)


# ============================================================================ policy files
def test_policy_roundtrip_records_checksum_and_obs_dim(tmp_path):
    pol = small_policy(3)
    pdir = save_policy(pol, tmp_path / "pol", meta={"recipe": "test"})
    rec = json.loads((pdir / "policy.json").read_text())
    assert rec["format"] == 2 and rec["class"] == "PolicyMLP" and rec["obs_dim"] == 108 and rec["action_dim"] == 6
    assert rec["weights"]["sha256"] == sha256_file(pdir / "policy.pt")
    loaded = load_policy(pdir)
    x = torch.randn(5, 108) * 3
    assert torch.equal(loaded.act(x), pol.act(x)) and loaded.act(x).abs().max() <= 1


def test_flipped_bytes_in_a_policy_file_are_refused(tmp_path):
    pdir = save_policy(small_policy(), tmp_path / "pol")
    flip(pdir / "policy.pt")
    with pytest.raises(IntegrityError, match=r"policy\.pt: SHA-256 mismatch"):
        load_policy(pdir)


def test_empty_and_truncated_policy_weights_are_refused(tmp_path):
    pdir = save_policy(small_policy(), tmp_path / "pol")
    full = (pdir / "policy.pt").read_bytes()
    (pdir / "policy.pt").write_bytes(b"")
    with pytest.raises(IntegrityError, match=r"policy\.pt: empty file"):
        load_policy(pdir)
    (pdir / "policy.pt").write_bytes(full[: len(full) // 2])
    with pytest.raises(IntegrityError, match="SHA-256 mismatch"):
        load_policy(pdir)
    (pdir / "policy.json").write_text((pdir / "policy.json").read_text()[:40])
    with pytest.raises(IntegrityError, match=r"policy\.json: not valid JSON"):
        load_policy(pdir)


def test_architecture_mismatch_names_what_differs(tmp_path):
    pdir = save_policy(small_policy(), tmp_path / "pol")
    rec = json.loads((pdir / "policy.json").read_text())
    rec["config"]["hidden"] = [16, 9]
    (pdir / "policy.json").write_text(json.dumps(rec))
    with pytest.raises(
        IntegrityError, match=r"architecture mismatch.*layers\.1\.weight: weights \(8, 16\) vs config \(9, 16\)"
    ):
        load_policy(pdir)
    rec["config"]["hidden"] = [16]
    (pdir / "policy.json").write_text(json.dumps(rec))
    with pytest.raises(IntegrityError, match=r"unexpected keys \['layers\.2\.bias', 'layers\.2\.weight'\]"):
        load_policy(pdir)


def test_observation_size_mismatch_is_refused(tmp_path):
    pdir = save_policy(small_policy(obs_dim=100), tmp_path / "pol")
    with pytest.raises(IntegrityError, match=r"observations of size 100, but this env's observation has 108"):
        load_policy(pdir)
    assert load_policy(pdir, obs_dim=None).obs_dim == 100  # explicit opt-out for toy tasks


def test_unknown_class_and_unsafe_content_are_refused(tmp_path):
    class Other(torch.nn.Module):
        def config(self):
            return {}

    with pytest.raises(TypeError, match="policy classes are"):
        save_policy(Other(), tmp_path / "x")
    pdir = save_policy(small_policy(), tmp_path / "pol")
    rec = json.loads((pdir / "policy.json").read_text())
    rec["class"] = "os.system"
    (pdir / "policy.json").write_text(json.dumps(rec))
    with pytest.raises(IntegrityError, match="unknown policy class 'os.system'"):
        load_policy(pdir)


class _Evil:
    target = ""

    def __reduce__(self):
        return (Path.touch, (Path(_Evil.target),))


def test_unpickling_code_is_refused_without_torchs_advice(tmp_path):
    """Even with a matching checksum, a file that needs code to load is refused — and the
    message never suggests weights_only=False."""
    _Evil.target = str(tmp_path / "pwned")
    path = tmp_path / "ckpt_000001.pt"
    torch.save({"x": _Evil()}, path)
    checksum_path(path).write_text(f"{sha256_file(path)}  {path.name}\n")
    with pytest.raises(IntegrityError) as e:
        load_checkpoint(path)
    assert (
        "ckpt_000001.pt" in str(e.value)
        and "weights_only=False" not in str(e.value)
        and "will likely succeed" not in str(e.value)
    )
    assert not (tmp_path / "pwned").exists()


def test_format_1_policy_loads_with_an_unverified_warning(tmp_path):
    pol = small_policy()
    pdir = tmp_path / "old"
    pdir.mkdir()
    torch.save(pol.state_dict(), pdir / "policy.pt")
    (pdir / "policy.json").write_text(
        json.dumps({"format": 1, "class": "PolicyMLP", "config": pol.config(), "meta": {}})
    )
    with pytest.warns(UserWarning, match="NOT verified"):
        loaded = load_policy(pdir)
    assert torch.equal(loaded.act(torch.ones(1, 108)), pol.act(torch.ones(1, 108)))


def test_unknown_top_level_fields_are_refused(tmp_path):
    pdir = save_policy(small_policy(), tmp_path / "pol")
    rec = json.loads((pdir / "policy.json").read_text())
    (pdir / "policy.json").write_text(json.dumps({**rec, "loader": "os.system", "extra": 1}))
    with pytest.raises(IntegrityError, match=r"policy\.json: unknown fields \['extra', 'loader'\]") as e:
        load_policy(pdir)
    assert "\n" not in str(e.value)


def test_action_size_is_checked_when_asked(tmp_path):
    """``load_policy(uri, action_dim=6)`` refuses a policy acting with another size, naming both; None: no check."""
    pdir = save_policy(small_policy(out_dim=3), tmp_path / "three")
    with pytest.raises(IntegrityError, match=r"three: the policy's actions have size 3, but 6 are expected") as e:
        load_policy(pdir, action_dim=6)
    assert "\n" not in str(e.value)
    assert load_policy(pdir).act(torch.zeros(1, 108)).shape == (1, 3)  # default: no check
    ckpt = save_checkpoint(tmp_path / "ckpts", 1, {"policy_spec": policy_spec(small_policy(out_dim=3))})
    with pytest.raises(IntegrityError, match="size 3, but 6"):
        load_policy(ckpt, action_dim=6)
    assert load_policy(save_policy(small_policy(), tmp_path / "six"), action_dim=6).act(torch.zeros(2, 108)).shape == (
        2,
        6,
    )


# ============================================================================ checkpoints
def test_checkpoint_checksums_empty_truncated_and_fallback(tmp_path):
    for g in (2, 4, 6):
        save_checkpoint(tmp_path, g, {"generation": g, "t": torch.arange(100)}, keep=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "ckpt_000004.pt",
        "ckpt_000004.pt.sha256",
        "ckpt_000006.pt",
        "ckpt_000006.pt.sha256",
    ]
    flip(tmp_path / "ckpt_000006.pt")
    with pytest.raises(IntegrityError, match=r"ckpt_000006\.pt: SHA-256 mismatch"):
        load_checkpoint(tmp_path / "ckpt_000006.pt")
    path, payload, skipped = latest_valid_checkpoint(tmp_path)
    assert path.name == "ckpt_000004.pt" and payload["generation"] == 4 and skipped[0][0].name == "ckpt_000006.pt"
    (tmp_path / "ckpt_000006.pt").write_bytes(b"")
    with pytest.raises(IntegrityError, match="empty file"):
        load_checkpoint(tmp_path / "ckpt_000006.pt")
    # truncated with a checksum that matches the truncated bytes: still a clear error, not EOFError
    data = (tmp_path / "ckpt_000004.pt").read_bytes()[:300]
    (tmp_path / "ckpt_000004.pt").write_bytes(data)
    checksum_path(tmp_path / "ckpt_000004.pt").write_text(
        f"{sha256_file(tmp_path / 'ckpt_000004.pt')}  ckpt_000004.pt\n"
    )
    with pytest.raises(IntegrityError, match=r"ckpt_000004\.pt: truncated or not a torch tensor file"):
        load_checkpoint(tmp_path / "ckpt_000004.pt")
    checksum_path(tmp_path / "ckpt_000004.pt").unlink()
    with pytest.raises(IntegrityError, match="no checksum file"):
        load_checkpoint(tmp_path / "ckpt_000004.pt")
    assert latest_valid_checkpoint(tmp_path)[0] is None


def test_load_policy_reads_any_checkpoint_with_a_policy_spec(tmp_path):
    pol = small_policy(1)
    path = save_checkpoint(tmp_path, 7, {"step": 7, "policy_spec": policy_spec(pol)})
    x = torch.randn(4, 108)
    assert torch.equal(load_policy(path).act(x), pol.act(x))
    flip(path)
    with pytest.raises(IntegrityError, match="SHA-256 mismatch"):
        load_policy(path)


def test_ppo_actor_critic_uses_the_same_format(tmp_path):
    """The PPO stage's module (torchrl_bldg.modules.ppo, lazily whitelisted) round-trips and
    acts deterministically like any policy."""
    ppo = pytest.importorskip("torchrl_bldg.modules.ppo", reason="the PPO module is not in this checkout yet")
    es = small_policy(2)
    ac = ppo.make_ppo_actor_critic(es) if hasattr(ppo, "make_ppo_actor_critic") else ppo.PPOActorCritic.from_config({})
    pdir = save_policy(ac, tmp_path / "ppo")
    assert json.loads((pdir / "policy.json").read_text())["class"] == "PPOActorCritic"
    loaded = load_policy(pdir)
    x = torch.randn(6, 108) * 2
    assert torch.equal(loaded.act(x), ac.act(x)) and loaded.act(x).abs().max() <= 1


# ============================================================================ registry aliases
def _run_with(tmp_path, uri, name: str, best_cost: float, final_cost: float, seed: int):
    best, final = small_policy(seed), small_policy(seed + 100)
    with TrackingRun("reg", tmp_path / name / "local", uri=uri) as run:
        run.log_artifact(save_policy(best, tmp_path / name / "policy_best"), "policy_best")
        run.log_artifact(save_policy(final, tmp_path / name / "policy"), "policy")
        assert run.flush()
        rid = run.run_id
    reg = register_run(
        rid,
        "bldg-t",
        {"artifact_path": "policy_best", "val_cost": best_cost, "step": 10},
        {"artifact_path": "policy", "val_cost": final_cost, "step": 20},
        uri=uri,
        protocol="p1",
    )
    return reg, best, final


def test_champion_is_the_best_validated_version_and_last_the_latest_final(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"
    x = torch.randn(3, 108)
    r1, b1, _ = _run_with(tmp_path, uri, "a", 5.0, 6.0, 0)
    assert (r1["best_version"], r1["final_version"], r1["champion"]) == ("1", "2", "1")
    r2, _, f2 = _run_with(tmp_path, uri, "b", 7.0, 8.0, 1)  # worse: champion stays
    assert r2["champion"] == "1" and not r2["promoted"]
    assert torch.equal(load_policy("models:/bldg-t@champion", tracking_uri=uri).act(x), b1.act(x))
    assert torch.equal(load_policy("models:/bldg-t@last", tracking_uri=uri).act(x), f2.act(x))
    r3, b3, _ = _run_with(tmp_path, uri, "c", 3.0, 4.0, 2)
    assert r3["champion"] == r3["best_version"] and r3["promoted"]
    assert torch.equal(load_policy("models:/bldg-t@champion", tracking_uri=uri).act(x), b3.act(x))
    assert torch.equal(load_policy(f"models:/bldg-t/{r1['best_version']}", tracking_uri=uri).act(x), b1.act(x))


def test_load_policy_from_a_missing_store_fails_clearly(tmp_path):
    """A registry URI against a store that does not exist is refused (tracking.store's check),
    and no empty store is created on the way."""
    from torchrl_bldg.tracking import store

    missing = tmp_path / "elsewhere" / "mlflow.db"
    with pytest.raises(store.StoreError, match=r"no MLflow store at .*elsewhere/mlflow.db"):
        load_policy("models:/bldg-es@champion", tracking_uri=f"sqlite:///{missing}")
    assert not missing.exists()
