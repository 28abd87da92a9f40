"""The configurable observation (``ObservationSpec``, torchrl_bldg/envs/layout.py; issue 30, "value of
information" and "zone history"): the default is the paper's 108-vector bit for bit; the zone-history
lags are the temperatures the ROM's own state is built from; the perfect forecast is the dataset's rows
and the noisy one exactly MPC's noisy forecast (one noise model, moved to the data layer); the
differentiable rollout (DPC), the stepping env, the Gymnasium face and the plant observation build the
same vector; a policy records the spec it reads, reloads with it, is evaluated in an env of its spec,
and meets a clear error in another env."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.rom import ARXParams
from torchrl_bldg.building.rom_lagged import lagged_history_terms
from torchrl_bldg.data.dataset import DayError
from torchrl_bldg.data.dr import DREvent, EpisodeSpec
from torchrl_bldg.envs import (
    DEFAULT_OBS,
    OBS_HIGH,
    OBS_LOC,
    OBS_LOW,
    OBS_SCALE,
    OBS_SLICES,
    BuildingEnv,
    BuildingSim,
    FiveZoneGymEnv,
    ObservationSpec,
    normalize_observation,
    split_observation,
)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))

CASES = [EpisodeSpec(7, 9), EpisodeSpec(8, 3, DREvent(150, 30, 40.0))]
F64 = torch.float64
ZERO = ObservationSpec()
LAGS3 = ObservationSpec(zone_history=3)
PERFECT3 = ObservationSpec(zone_history=3, forecast="perfect")


def rom_of_lags(rom: ARXParams, lags: int = 3) -> ARXParams:
    """``rom`` when it has ``lags`` lags, else the same dynamics written with ``lags`` (zero
    coefficients on the extra lags): the zone history needs a ROM whose state holds it."""
    if max(rom.n_a, rom.n_b) >= lags:
        return rom
    a = np.pad(rom.a, ((0, 0), (0, lags - rom.n_a)))
    b = np.pad(rom.b, ((0, 0), (0, lags - rom.n_b), (0, 0)))
    return ARXParams(a=a, b=b, offset=rom.offset, c_p=rom.c_p, metrics=rom.metrics, meta=rom.meta)


@pytest.fixture(scope="module")
def bldg(building_data):
    ds, rom = building_data
    return ds, rom_of_lags(rom)


def env_of(bldg, spec, cases=CASES, **kw):
    ds, rom = bldg
    kw.setdefault("dtype", F64)
    return BuildingEnv(len(cases), mode="eval", cases=cases, dataset=ds, rom=rom, obs=spec, **kw)


def step_all(env, n, seed=0):
    """``n`` steps of random actions: the TensorDicts at steps 0 … n and the actions."""
    g = torch.Generator().manual_seed(seed)
    td = env.reset()
    tds, acts = [td], []
    for _ in range(n):
        a = torch.rand(env.batch_size[0], C.ACTION_DIM, generator=g, dtype=F64) * 2 - 1
        td.set("action", a)
        td = env.step(td).get("next")
        tds.append(td)
        acts.append(a)
    return tds, acts


# ----------------------------------------------------------------------------- the layout
def test_default_spec_is_the_papers_108_vector_bit_for_bit(bldg):
    assert DEFAULT_OBS == ZERO and ZERO.dim == 108 and ZERO.pieces == C.OBS_PIECES
    assert dict(ZERO.slices) == OBS_SLICES and not ZERO.rows_after_day
    # the known normalization of PROBLEM.md §3, slot by slot
    loc = np.r_[[24.0] * 5, [25.0] * 48, 0.5, 0.0, 0.0, [55.0] * 48, 0.5, [0.5] * 3]
    scale = np.r_[[6.0] * 5, [15.0] * 48, 0.5, 1.0, 1.0, [25.0] * 48, 0.5, [0.5] * 3]
    high = np.r_[[10.0] * 53, [1.0] * 3, [3.0] * 48, [1.0] * 4]
    for got, want in ((ZERO.loc, loc), (OBS_LOC, loc), (ZERO.scale, scale), (OBS_SCALE, scale)):
        assert np.array_equal(got, want)
    assert np.array_equal(OBS_HIGH, high) and np.array_equal(OBS_LOW, -high)
    # the env's vector from the raw dataset rows, by hand: identical bits
    env = env_of(bldg, None, cases=CASES[:1])
    (td0, td1), _ = step_all(env, 1)
    core = env._core
    r0 = core.valid_days[(7, 9)]
    rows = bldg[0].baseline.iloc[r0 - 48 + 1 : r0 + 1]  # step 1: rows r0-47 … r0
    hand = torch.cat(
        [
            (td1["T_zone"][0] - 24.0) / 6.0,
            (torch.tensor(rows["T_out"].to_numpy(), dtype=F64) - 25.0) / 15.0,
            torch.tensor(
                [float(core.weekday_row[r0]) * 2 - 1, np.sin(2 * np.pi / 288), np.cos(2 * np.pi / 288)], dtype=F64
            ),
            (torch.full((48,), 80.0, dtype=F64) - 55.0) / 25.0,
            torch.tensor([1 / 288 * 2 - 1], dtype=F64),
            torch.tensor([0.7, 0.2, 0.1], dtype=F64) * 2 - 1,
        ]
    )
    torch.testing.assert_close(td1["observation"][0], hand, rtol=0, atol=1e-15)
    lean = env_of(bldg, None, cases=CASES[:1], physical_pieces=False)
    assert torch.equal(step_all(lean, 1)[0][1]["observation"], td1["observation"])


def test_dims_of_the_specs_and_the_faces_follow_them(bldg):
    dims = {(1, "none"): 108, (3, "none"): 118, (3, "perfect"): 214, (1, "perfect"): 204, (2, "noisy"): 209}
    for (h, fc), dim in dims.items():
        spec = ObservationSpec(h, fc, 4 if fc == "noisy" else 0)
        assert spec.dim == dim and spec.loc.shape == spec.high.shape == (dim,)
    s = PERFECT3.slices
    assert list(s)[6:] == ["T_zone_lags", "T_out_forecast", "Q_solar_forecast"]
    assert (s["T_zone_lags"], s["T_out_forecast"], s["Q_solar_forecast"]) == (
        slice(108, 118),
        slice(118, 166),
        slice(166, 214),
    )
    assert PERFECT3.loc[166] == PERFECT3.scale[166] == 6.0 and PERFECT3.loc[108] == 24.0 and PERFECT3.loc[118] == 25.0
    env = env_of(bldg, PERFECT3)
    assert env.observation_spec["observation"].shape == (2, 214) and env.reset()["observation"].shape == (2, 214)
    assert (
        env.observation_spec["T_zone_lags"].shape == (2, 10)
        and env.observation_spec["Q_solar_forecast"].shape[-1] == 48
    )
    gym = FiveZoneGymEnv(mode="eval", cases=CASES[:1], dataset=bldg[0], rom=bldg[1], obs=PERFECT3)
    assert gym.observation_space.shape == (214,) and gym.observation_space.high[200] == 10.0
    obs, _ = gym.reset()
    assert obs.shape == (214,)


def test_invalid_specs_raise_clear_errors(bldg, first_order_data):
    bad = [
        ({"zone_history": 0}, "zone_history=0: must be an integer >= 1"),
        ({"zone_history": 1.5}, "zone_history=1.5"),
        ({"zone_history": True}, "zone_history=True"),
        ({"zone_history": "3"}, "zone_history='3'"),
        ({"forecast": "yes"}, "forecast='yes': use one of none, perfect, noisy"),
        ({"forecast_seed": -1, "forecast": "noisy"}, "forecast_seed=-1"),
        ({"forecast_seed": 2}, "only the noisy forecast has a seed"),
    ]
    for kw, msg in bad:
        with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
            ObservationSpec(**kw)
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['horizon'\]"):
        ObservationSpec.coerce({"horizon": 3})
    with pytest.raises(ValueError, match=r"zone_history=4: at most the ROM's lags .*\(n_a=3, n_b=3\) has 3"):
        env_of(bldg, ObservationSpec(zone_history=4))
    ds1, rom1 = first_order_data
    with pytest.raises(ValueError, match="zone_history=2: at most the ROM's lags"):
        BuildingSim(1, dataset=ds1, rom=rom1, obs={"zone_history": 2})
    # a forecast needs the 48 rows after the day: the dataset's last day is not a usable day
    last = max(env_of(bldg, None)._core.valid_days)
    env_of(bldg, None, cases=[EpisodeSpec(*last)])  # without a forecast it is
    with pytest.raises(DayError, match=r"day 0?\d-\d\d is not a usable day .*forecast, the 48 rows after it"):
        env_of(bldg, ObservationSpec(forecast="perfect"), cases=[EpisodeSpec(*last)])
    import es as es_recipe  # recipes/es.py (registers its schema)

    with pytest.raises(ValueError, match=r"obs\.zone_history=0: must be an integer >= 1"):
        es_recipe.load_config(es_recipe.DEFAULT_CONFIG, ["obs.zone_history=0"])
    with pytest.raises(ValueError, match=r"obs: zone_history=2, forecast=none is the building's observation"):
        es_recipe.load_config(es_recipe.DEFAULT_CONFIG, ["obs.zone_history=2", "task.name=tracking"])


def test_normalize_and_split_round_trip_and_every_face_writes_the_same_vector(bldg):
    g = torch.Generator().manual_seed(1)
    for spec in (ZERO, LAGS3, PERFECT3, ObservationSpec(2, "noisy", 5)):
        pieces = {k: 10 + 20 * torch.rand(3, w, generator=g, dtype=F64) for k, w in spec.pieces}
        x = normalize_observation(pieces, spec)
        assert x.shape == (3, spec.dim)
        back = split_observation(x, spec)
        assert list(back) == list(spec.piece_keys)
        for k in pieces:
            torch.testing.assert_close(back[k], pieces[k], rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="must have 214 entries .*zone_history=3, forecast=perfect"):
        split_observation(torch.zeros(2, 108), PERFECT3)
    spec = ObservationSpec(3, "noisy", 2)
    env = env_of(bldg, spec)
    tds, acts = step_all(env, 6)
    lean = env_of(bldg, spec, physical_pieces=False)
    tds_lean, _ = step_all(lean, 6)
    gym = FiveZoneGymEnv(mode="eval", cases=CASES[1:], dataset=bldg[0], rom=bldg[1], obs=spec, dtype=F64)
    obs, _ = gym.reset()
    for t, td in enumerate(tds):
        pieces = {k: td[k] for k in spec.piece_keys}
        torch.testing.assert_close(normalize_observation(pieces, spec), td["observation"], rtol=0, atol=1e-13)
        torch.testing.assert_close(tds_lean[t]["observation"], td["observation"], rtol=0, atol=1e-13)
        np.testing.assert_allclose(obs, td["observation"][1].numpy(), rtol=0, atol=1e-6)  # float32 Box
        if t < len(acts):
            obs, *_ = gym.step(acts[t][1].numpy())


# ----------------------------------------------------------------------------- zone history
def test_zone_history_lags_are_the_temperatures_the_rom_state_is_built_from(bldg):
    env = env_of(bldg, LAGS3)
    tds, acts = step_all(env, 5, seed=3)
    core = env._core
    r0 = torch.tensor([core.valid_days[(c.month, c.day)] for c in CASES])
    lag = lambda td: td["T_zone_lags"].reshape(2, 2, 5)  # noqa: E731  [T_{t-1}, T_{t-2}]
    # before the episode: the baseline run's temperatures, those the ROM's initial history terms use
    torch.testing.assert_close(lag(tds[0]), torch.stack([core.T_init_row[r0 - 2], core.T_init_row[r0 - 3]], 1))
    assert torch.equal(lag(tds[1])[:, 0], tds[0]["T_zone"]) and torch.equal(lag(tds[1])[:, 1], core.T_init_row[r0 - 2])
    for t in range(2, 6):
        assert torch.equal(lag(tds[t]), torch.stack([tds[t - 1]["T_zone"], tds[t - 2]["T_zone"]], 1)), t
    # the ROM's hidden state (its pending history terms) is a function of exactly these temperatures:
    # rebuilt from the observation's lags, the last two actions and rows, it is the env's own
    t = 5
    rows = r0.unsqueeze(-1) + torch.tensor([t - 2, t - 1])
    a = torch.stack([env._core.to_physical_clipped(x) for x in acts[t - 2 : t]], 1)  # (n, 2, 6)
    T_past = torch.stack([lag(tds[t])[:, 1], lag(tds[t])[:, 0]], 1)  # oldest first
    pending = lagged_history_terms(
        core.rom.coefficients(), T_past, a[..., :5], a[..., 5], core.T_out[rows], core.Q_solar[rows], core.Q_int[rows]
    )
    torch.testing.assert_close(pending, env._pending, rtol=1e-12, atol=1e-12)


# ----------------------------------------------------------------------------- forecasts
def test_perfect_forecast_is_the_datasets_next_48_rows(bldg):
    env = env_of(bldg, ObservationSpec(forecast="perfect"))
    core, base = env._core, bldg[0].baseline
    env.reset()
    ep = env._ep
    qcols = [f"Q_solar_{i}" for i in range(1, 6)]
    for t in (0, 100, 287, 288):  # 287 and 288 (after the last step) read the next day's rows
        p = core.physical_observation(ep.T_init, torch.full((2,), t), ep)
        for b, c in enumerate(CASES):
            r = core.valid_days[(c.month, c.day)] + t
            rows = base.iloc[r : r + 48]
            np.testing.assert_array_equal(p["T_out_forecast"][b].numpy(), rows["T_out"].to_numpy())
            np.testing.assert_allclose(p["Q_solar_forecast"][b].numpy(), rows[qcols].sum(1).to_numpy(), rtol=1e-14)
            # the interval of step t is row r0+t: the forecast starts with it, the history ends just before
            assert (
                p["T_out_forecast"][b, 0] == base["T_out"].iloc[r]
                and p["T_out_hist"][b, -1] == base["T_out"].iloc[r - 1]
            )


def test_noisy_forecast_is_mpcs_noisy_forecast_one_noise_model(bldg):
    from torchrl_bldg.control import forecast as ctl_forecast
    from torchrl_bldg.data import forecast_noise
    from torchrl_bldg.evaluation.closed_loop import env_exogenous

    for name in ("ForecastNoise", "ar1_noise", "noise_rng"):  # re-exported, not copied
        assert getattr(ctl_forecast, name) is getattr(forecast_noise, name)
    noise = forecast_noise.ForecastNoise()
    long, day = forecast_noise.forecast_errors(noise, 3, 8, 3, 336), forecast_noise.forecast_errors(noise, 3, 8, 3)
    for k in day:
        assert np.array_equal(long[k][:288], day[k])  # the window past midnight continues the day's error
    env = env_of(bldg, ObservationSpec(forecast="noisy", forecast_seed=3))
    perfect = env_of(bldg, ObservationSpec(forecast="perfect"))
    other = env_of(bldg, ObservationSpec(forecast="noisy", forecast_seed=4))
    exo = env_exogenous(env)
    mpc = ctl_forecast.Forecaster("noisy", seed=3)
    ts = torch.tensor([0, 57, 240])
    for e in (env, perfect, other):
        e.reset()
    for b, spec in enumerate(CASES):
        fc = mpc.apply(ctl_forecast.EpisodeArrays.from_spec(exo, spec), exo, spec)  # what MPC-ROM (noisy) plans with
        for t in ts.tolist():
            p = env._core.physical_observation(env._ep.T_init, torch.full((2,), t), env._ep)
            np.testing.assert_array_equal(p["T_out_forecast"][b].numpy(), fc.T_out[t : t + 48])
            np.testing.assert_allclose(p["Q_solar_forecast"][b].numpy(), fc.Q_solar[t : t + 48].sum(-1), rtol=1e-14)
    T = env._ep.T_init
    t = torch.zeros(2, dtype=torch.long)
    noisy, exact, seed4 = (e._core.physical_observation(T, t, e._ep)["T_out_forecast"] for e in (env, perfect, other))
    assert 0.05 < float((noisy - exact).abs().mean()) < 3.0 and not torch.equal(noisy, seed4)


# ----------------------------------------------------------------------------- DPC and the plant
def test_dpc_observation_is_the_envs_and_carries_the_gradient(bldg):
    from torchrl_bldg.dpc import DPC, DPCConfig
    from torchrl_bldg.modules import PolicyMLP

    spec = ObservationSpec(3, "noisy", 1)
    env = env_of(bldg, spec)
    policy = PolicyMLP(6, hidden=(16,), seed=0, obs=spec).double()
    seen = []

    def recording(obs):
        seen.append(obs.clone())
        return PolicyMLP.act(policy, obs)

    policy.act = recording  # what DPC.loss calls
    dpc = DPC(policy, DPCConfig(steps=2, episodes_per_step=2))
    loss, _ = dpc.loss(env, env.eval_cases)
    assert len(seen) == 288 and seen[5].requires_grad and seen[5].grad_fn is not None
    lag = spec.slices["T_zone_lags"]
    g = torch.autograd.grad(seen[3][:, lag].sum(), policy.layers[0].weight, retain_graph=True)[0]
    assert torch.isfinite(g).all() and g.abs().sum() > 0  # the lags depend on the earlier actions
    td = env.reset()
    for t in range(288):
        torch.testing.assert_close(td["observation"], seen[t].detach(), rtol=0, atol=1e-12, msg=f"step {t}")
        td.set("action", PolicyMLP.act(policy, td["observation"]).detach())
        td = env.step(td).get("next")


def test_plant_observation_is_the_envs(bldg):
    from torchrl_bldg.evaluation.energyplus import plant_observation

    for spec in (ZERO, PERFECT3):
        env = env_of(bldg, spec, cases=CASES[1:])
        tds, _ = step_all(env, 4)
        exo = env.episode_exogenous(0)
        for t, td in enumerate(tds):
            lags = td["T_zone_lags"][0].reshape(2, 5).numpy() if spec.zone_history > 1 else None
            x = plant_observation(
                td["T_zone"][0].numpy(), td["T_out_hist"][0].numpy(), exo["weekday"], t, exo, spec, lags
            )
            torch.testing.assert_close(x, td["observation"], rtol=0, atol=1e-13)


# ----------------------------------------------------------------------------- policies
def test_tiny_es_run_records_the_spec_reloads_and_evaluates_in_an_env_of_it(tmp_path):
    import es as es_recipe

    from torchrl_bldg.evaluation.protocol import ControllerSpec, run_protocol
    from torchrl_bldg.tracking import load_policy
    from torchrl_bldg.tracking.checkpoint import IntegrityError

    over = ["obs.zone_history=3", "obs.forecast=perfect", f"output_dir={tmp_path}", "run_name=es"]
    over += ["es.population_size=4", "es.episodes_per_member=1", "train.generations=2", "train.eval_every=2"]
    over += ["train.checkpoint_every=2", "tracking.enabled=false", "validation.days=[[7,2]]"]
    s = es_recipe.train(es_recipe.load_config(es_recipe.DEFAULT_CONFIG, over), progress=False)
    assert s["stopped"] == "completed"
    record = json.loads((Path(s["policy_dir"]) / "policy.json").read_text())
    assert record["obs_dim"] == 214 and record["config"]["obs"] == PERFECT3.as_dict()
    policy = load_policy(s["policy_dir"], obs_dim=None)
    assert policy.obs_spec == PERFECT3 and policy.obs_dim == 214
    assert load_policy(s["policy_dir"], obs_dim=PERFECT3).obs_spec == PERFECT3
    # evaluated on one day in an env built from the file's spec (the protocol's), equal to the lean rollout
    case = [EpisodeSpec(8, 2)]
    res = run_protocol([ControllerSpec("p", "policy", policy=policy)], case, progress=False)
    sim = BuildingSim(1, mode="eval", cases=case, obs=policy.obs_spec, dtype=F64)
    lean = sim.evaluate_policy(lambda obs: policy.act(obs.float()))  # as the protocol's PolicyActor casts
    assert res.results[0].totals["cost"] == pytest.approx(float(lean["cost"][0]), rel=1e-6)
    # another env: an error naming both specs, never a shape mismatch
    with pytest.raises(IntegrityError, match=r"size 214, but .* has 108 \(it reads zone_history=3, forecast=perfect"):
        load_policy(s["policy_dir"])
    with pytest.raises(IntegrityError, match=r"another observation .*perfect; the env's is .*forecast=noisy"):
        load_policy(s["policy_dir"], obs_dim=ObservationSpec(3, "noisy", 1))  # the same size: 214
    from torchrl_bldg.es import ESConfig, OpenAIES

    es = OpenAIES(policy, ESConfig(population_size=2))
    with pytest.raises(
        ValueError, match=r"reads the observation \(zone_history=3, forecast=perfect\) .*none, size 108"
    ):
        es.evaluate(BuildingSim(2))
    warm = over[2:] + ["run_name=warm", f"init_policy={s['policy_dir']}"]
    with pytest.raises(ValueError, match=r"zone_history=3, forecast=perfect; the env's is zone_history=1"):
        es_recipe.train(es_recipe.load_config(es_recipe.DEFAULT_CONFIG, warm), progress=False)


def test_old_policy_files_and_configs_are_the_default_spec():
    from torchrl_bldg.harness.resume import frozen_change
    from torchrl_bldg.modules import PolicyMLP
    from torchrl_bldg.tracking import load_policy

    pol = load_policy("pretrained:es-dpc")  # a shipped file: its config has no "obs"
    assert pol.obs_spec == DEFAULT_OBS and "obs" not in pol.config()
    assert "obs" not in PolicyMLP(6).config() and PolicyMLP.from_config(PolicyMLP(6, obs=LAGS3).config()).obs_dim == 118
    new = {"seed": 0, "obs": DEFAULT_OBS.as_dict()}
    assert frozen_change({"seed": 0}, new, ()) is None  # a run started before the obs: section resumes
    assert frozen_change({"seed": 0}, {**new, "obs": LAGS3.as_dict()}, ()) == ("obs.zone_history", 1, 3)
