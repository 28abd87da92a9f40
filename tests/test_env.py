"""BuildingEnv: ROM fidelity, observation layout, costs, DR sampling, resets, clipping."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.actions import to_normalized
from torchrl_bldg.building.rom import arx_step_numpy
from torchrl_bldg.control.rule_based import RuleBasedController
from torchrl_bldg.data.dataset import day_index
from torchrl_bldg.data.dr import DREvent, EpisodeSpec, evaluation_cases, p_bar_series
from torchrl_bldg.envs import (
    INFO_KEYS,
    OBS_SLICES,
    cases_to_td,
    controller_obs,
    normalize_observation,
    split_observation,
)
from torchrl_bldg.evaluation.rollout import ControllerActor

DR_EVENT = DREvent(start=150, duration=40, p_limit=35.0)
CASES = [
    EpisodeSpec(8, 3, None),
    EpisodeSpec(8, 3, DR_EVENT),
    EpisodeSpec(7, 17, DREvent(start=0, duration=30, p_limit=42.0)),  # DR from midnight
    EpisodeSpec(8, 8, DREvent(start=240, duration=48, p_limit=50.0)),  # runs close to the end of the day
]


def baseline_frame(ds):
    b = ds.baseline
    return b, day_index(b)


def plain_rom_day(ds, rom, month, day, actions_fn):
    """Reference: the day simulated with arx_step_numpy straight from the dataset frame."""
    b, days = baseline_frame(ds)
    r0 = days[(month, day)]
    T = b[[f"T_{i}" for i in range(1, 6)]].to_numpy()[r0 - 1].astype(np.float64)
    Qs = b[[f"Q_solar_{i}" for i in range(1, 6)]].to_numpy()
    Qi = b[[f"Q_int_{i}" for i in range(1, 6)]].to_numpy()
    Tout = b["T_out"].to_numpy()
    hours = b["hour"].to_numpy() + b["minute"].to_numpy() / 60.0
    wd = b["weekday"].to_numpy() > 0
    Ts, acts = [T], []
    for t in range(C.STEPS_PER_DAY):
        r = r0 + t
        a = np.asarray(actions_fn(t, {"T": T.copy(), "hour": hours[r], "weekday": bool(wd[r]), "step_of_day": t}))
        T = arx_step_numpy(rom, T, a[:5], a[5], Tout[r], Qs[r], Qi[r])
        Ts.append(T)
        acts.append(a)
    return np.stack(Ts), np.stack(acts), r0


# ----------------------------------------------------------------------------- ROM fidelity
def test_rule_based_rollout_matches_plain_rom(make_env1, first_order_data):
    """Done-criterion: batched rule-based rollout == plain ROM simulation, step for step (1e-5 °C)."""
    ds, rom = first_order_data
    env = make_env1(len(CASES), mode="eval", cases=CASES, dtype=torch.float64)
    ctrl = RuleBasedController()
    ro = env.rollout(400, ControllerActor(ctrl), break_when_any_done=True)
    assert ro.shape == (len(CASES), C.STEPS_PER_DAY)
    assert bool(ro["next", "done"][:, -1].all()) and not bool(ro["next", "done"][:, :-1].any())
    for b, case in enumerate(CASES):
        ref_T, ref_a, _ = plain_rom_day(ds, rom, case.month, case.day, lambda t, o: ctrl(o))
        T_env = torch.cat([ro["T_zone"][b, :1], ro["next", "T_zone"][b]]).numpy()
        assert np.abs(T_env - ref_T).max() < 1e-5, f"case {case.label}: max |ΔT| {np.abs(T_env - ref_T).max()}"
        a_env = ro["next", "action_physical"][b].numpy()
        assert np.abs(a_env - ref_a).max() < 1e-9
        assert ro["next", "cost"][b].sum().item() == pytest.approx(-ro["next", "reward"][b].sum().item(), rel=1e-12)


def test_float32_env_replays_plain_rom(make_env1, first_order_data):
    """float32 env: temperatures match the float64 plain ROM fed the env's own actions.

    (The rule-based closed loop itself is not a float32 check: its proportional band makes
    the loop gain > 1 between the flow limits, so rounding differences grow to ~1e-3 K.)
    """
    ds, rom = first_order_data
    env = make_env1(len(CASES), mode="eval", cases=CASES, dtype=torch.float32)
    ro = env.rollout(288, ControllerActor(RuleBasedController()))
    for b, case in enumerate(CASES):
        acts = ro["next", "action_physical"][b].double().numpy()
        ref_T, _, _ = plain_rom_day(ds, rom, case.month, case.day, lambda t, o: acts[t])
        T_env = torch.cat([ro["T_zone"][b, :1], ro["next", "T_zone"][b]]).double().numpy()
        assert np.abs(T_env - ref_T).max() < 1e-4


def test_temperature_and_action_trajectories_step_for_step_with_arbitrary_actions(make_env1, first_order_data):
    """Open-loop random actions (incl. out-of-bound values) drive env and plain ROM alike."""
    ds, rom = first_order_data
    env = make_env1(1, mode="eval", cases=[CASES[1]], dtype=torch.float64)
    g = torch.Generator().manual_seed(3)
    a_norm = torch.rand(C.STEPS_PER_DAY, 6, generator=g, dtype=torch.float64) * 2.4 - 1.2
    env.reset()
    td = env.reset()
    Ts = [td["T_zone"][0].numpy().copy()]
    for t in range(C.STEPS_PER_DAY):
        td["action"] = a_norm[t : t + 1]
        td = env.step(td)["next"].clone()
        Ts.append(td["T_zone"][0].numpy().copy())
    low, high = np.asarray(C.ACTION_LOW), np.asarray(C.ACTION_HIGH)
    phys = low + (np.clip(a_norm.numpy(), -1, 1) + 1) * 0.5 * (high - low)
    ref_T, _, _ = plain_rom_day(ds, rom, 8, 3, lambda t, o: phys[t])
    assert np.abs(np.stack(Ts) - ref_T).max() < 1e-5


# ----------------------------------------------------------------------------- observation layout
def test_observation_layout_and_normalization(make_env, building_data):
    ds, _ = building_data
    b, days = baseline_frame(ds)
    env = make_env(len(CASES), mode="eval", cases=CASES, dtype=torch.float64)
    const = torch.tensor([0.3, -0.2, 0.1, 0.0, 0.5, -0.4], dtype=torch.float64)
    ro = env.rollout(288, lambda td: td.set("action", const.expand(len(CASES), 6).clone()))
    assert ro["observation"].shape == (len(CASES), 288, 108)
    Tout = b["T_out"].to_numpy()
    for i, case in enumerate(CASES):
        r0 = days[(case.month, case.day)]
        pbar = p_bar_series(case.dr)
        wd = float(b["weekday"].iat[r0])
        for t in (0, 1, 47, 48, 100, 149, 150, 189, 190, 250, 287, 288):
            td = ro[i, t] if t < 288 else ro[i, 287]["next"]
            obs = td["observation"].numpy()
            T = td["T_zone"].numpy()
            np.testing.assert_allclose(obs[0:5], (T - 24.0) / 6.0, atol=1e-12)
            hist = Tout[r0 + t - 48 : r0 + t]
            np.testing.assert_allclose(obs[5:53], (hist - 25.0) / 15.0, atol=1e-12)
            np.testing.assert_allclose(td["T_out_hist"].numpy(), hist, atol=1e-12)
            ang = 2 * math.pi * (t / 12.0) / 24.0
            np.testing.assert_allclose(obs[53:56], [2 * wd - 1, math.sin(ang), math.cos(ang)], atol=1e-12)
            np.testing.assert_allclose(obs[56:104], (pbar[t : t + 48] - 55.0) / 25.0, atol=1e-12)
            np.testing.assert_allclose(td["p_bar"].numpy(), pbar[t : t + 48], atol=1e-12)
            assert obs[104] == pytest.approx(2 * t / 288 - 1, abs=1e-12)
            in_dr = case.dr is not None and case.dr.start <= t < case.dr.start + case.dr.duration
            w = np.asarray(C.W_DR if in_dr else C.W_NORMAL)
            np.testing.assert_allclose(obs[105:108], 2 * w - 1, atol=1e-12)
            np.testing.assert_allclose(td["weights"].numpy(), w, atol=1e-12)
            assert int(td["step_of_day"]) == t
            assert (int(td["month"]), int(td["day"])) == (case.month, case.day)
    # pieces ↔ vector, both directions, and slot table
    pieces = {k: ro[k] for k in OBS_SLICES}
    torch.testing.assert_close(normalize_observation(pieces), ro["observation"])
    back = split_observation(ro["observation"])
    for k in OBS_SLICES:
        torch.testing.assert_close(back[k], ro[k])
    assert sum(s.stop - s.start for s in OBS_SLICES.values()) == 108


def test_dr_announced_47_steps_before_start_in_lookahead(make_env):
    """P̄ look-ahead = P̄_t … P̄_{t+47}: the event first shows at t = start-47, in the last slot."""
    ev = DR_EVENT
    env = make_env(1, mode="eval", cases=[EpisodeSpec(8, 3, ev)], dtype=torch.float64)
    ro = env.rollout(288, lambda td: td.set("action", torch.zeros(1, 6, dtype=torch.float64)))
    pb = ro["p_bar"][0]
    lim = ev.p_limit
    assert not bool((pb[: ev.start - 47] == lim).any())
    first = int(torch.nonzero((pb == lim).any(-1))[0])
    assert first == ev.start - 47 == ev.start - C.DR_NOTICE_STEPS + 1
    assert pb[first, 47].item() == lim and bool((pb[first, :47] == C.P_BAR_NORMAL).all())
    assert bool((pb[ev.start, : ev.duration] == lim).all())
    # p_bar_now of step t is the first look-ahead slot
    torch.testing.assert_close(ro["next", "p_bar_now"][0], pb[:, 0])


# ----------------------------------------------------------------------------- costs
def _hand_costs(T_next, m, T_da, T_out, band, p_bar, w):
    """Costs from the paper's equations written out by hand."""
    lo, hi = band
    D = 0.0
    for x in T_next:
        if x > hi:
            D += max(x - hi, (x - hi) ** 2)
        elif x < lo:
            D += max(lo - x, (lo - x) ** 2)
    tot = sum(m)
    P = 1.0 * (T_out - T_da) * tot + 0.0076 * tot**3 + 4.8865
    E = P * 5.0 / 60.0
    V = (P - p_bar) ** 2 if P >= p_bar else 0.0
    return D, E, V, P, w[0] * D + w[1] * E + w[2] * V


def test_reward_is_minus_weighted_cost_on_hand_computed_cases(make_env1, first_order_data):
    ds, rom = first_order_data
    b, days = baseline_frame(ds)
    specs = [
        EpisodeSpec(8, 4, None),  # normal weights, P̄ = 80
        EpisodeSpec(8, 4, DREvent(start=0, duration=24, p_limit=30.0)),  # DR at step 0, P > P̄
        EpisodeSpec(8, 4, DREvent(start=0, duration=24, p_limit=30.0)),  # DR, low power: V = 0
    ]
    env = make_env1(3, dtype=torch.float64)
    cases = env.cases_to_td(specs)
    # zone temperatures spanning: quadratic below / linear below / inside / linear above / quadratic above
    cases["T_init"] = torch.tensor([[18.0, 21.6, 25.0, 28.4, 33.0]] * 3, dtype=torch.float64)
    td = env.reset(cases)
    phys = torch.tensor(
        [[1.0, 1.0, 1.0, 1.0, 2.0, 12.0], [2.2, 2.2, 2.2, 2.2, 3.2, 10.0], [0.22, 0.22, 0.22, 0.22, 0.32, 16.0]],
        dtype=torch.float64,
    )
    td["action"] = to_normalized(phys)
    nxt = env.step(td)["next"]
    r0 = days[(8, 4)]
    T_out = float(b["T_out"].iat[r0])
    Qs = b[[f"Q_solar_{i}" for i in range(1, 6)]].to_numpy()[r0]
    Qi = b[[f"Q_int_{i}" for i in range(1, 6)]].to_numpy()[r0]
    band = C.COMFORT_UNOCCUPIED  # 00:00 is never occupied
    regimes = set()
    for i in range(3):
        a = phys[i].numpy()
        T_next = arx_step_numpy(rom, cases["T_init"][i].numpy(), a[:5], a[5], T_out, Qs, Qi)
        in_dr = specs[i].dr is not None
        w = C.W_DR if in_dr else C.W_NORMAL
        p_bar = specs[i].dr.p_limit if in_dr else C.P_BAR_NORMAL
        D, E, V, P, cost = _hand_costs(T_next, a[:5], a[5], T_out, band, p_bar, w)
        for x in T_next:
            dev = max(band[0] - x, x - band[1], 0.0)
            regimes.add("in" if dev == 0 else ("lin" if dev < 1 else "quad"))
        assert nxt["power"][i].item() == pytest.approx(P, abs=1e-9)
        assert nxt["energy"][i].item() == pytest.approx(E, abs=1e-9)
        assert nxt["discomfort"][i].item() == pytest.approx(D, abs=1e-9)
        assert nxt["dr_violation"][i].item() == pytest.approx(V, abs=1e-7)
        assert nxt["cost"][i].item() == pytest.approx(cost, abs=1e-7)
        assert nxt["reward"][i, 0].item() == pytest.approx(-cost, abs=1e-7)
        assert nxt["p_bar_now"][i].item() == p_bar
        assert (nxt["comfort_low"][i].item(), nxt["comfort_high"][i].item()) == band
    assert regimes == {"in", "lin", "quad"}, regimes
    assert nxt["dr_violation"][1].item() > 0 and nxt["dr_violation"][2].item() == 0.0
    assert nxt["energy"][0].item() > 0 and nxt["cost"][0].item() > 0


def test_comfort_band_follows_occupancy_and_configurable_hours(make_env, building_data):
    ds, _ = building_data
    b, days = baseline_frame(ds)
    weekday = next(k for k, r in days.items() if k[0] == 8 and b["weekday"].iat[r] == 1 and r >= 48)
    weekend = next(k for k, r in days.items() if k[0] == 8 and b["weekday"].iat[r] == 0 and r >= 48)
    specs = [EpisodeSpec(*weekday), EpisodeSpec(*weekend)]
    for hours in (C.OCCUPIED_HOURS, (9.0, 17.0)):
        env = make_env(2, mode="eval", cases=specs, occupied_hours=hours, dtype=torch.float64)
        ro = env.rollout(288, lambda td: td.set("action", torch.zeros(2, 6, dtype=torch.float64)))
        hour = torch.arange(288, dtype=torch.float64) / 12
        occ = (hour >= hours[0]) & (hour < hours[1])
        lo = ro["next", "comfort_low"]
        assert torch.equal(lo[0], torch.where(occ, 23.0, 22.0).double())
        assert bool((lo[1] == 22.0).all()) and bool((ro["next", "comfort_high"][1] == 28.0).all())


# ----------------------------------------------------------------------------- DR sampler / train mode
def test_dr_sampler_statistics(make_env, building_data):
    ds, _ = building_data
    b, days = baseline_frame(ds)
    env = make_env(1, seed=11)
    n = 20000
    c = env.sample_cases(n)
    has = c["dr_duration"] > 0
    assert abs(has.double().mean().item() - 0.5) < 0.015
    start, dur, lim = c["dr_start"][has], c["dr_duration"][has], c["dr_limit"][has].double()
    assert start.min().item() == 132 and start.max().item() == 216  # 11:00 and 18:00 on the 5-min grid
    assert abs(start.double().mean().item() - 174.0) < 1.5
    assert len(torch.unique(start)) == 85
    chi = (lim - 30.0) / 20.0
    assert chi.min().item() >= 0 and chi.max().item() <= 1 and abs(chi.mean().item() - 0.5) < 0.02
    # d = 120 (χ + 1) minutes, rounded to 5-minute steps
    assert torch.equal(dur, torch.round(24.0 * (chi + 1.0)).long())
    assert dur.min().item() == 24 and dur.max().item() == 48
    assert bool((c["dr_start"][~has] == 0).all()) and bool((c["dr_limit"][~has] == 80.0).all())
    # days: July only, every July day drawn, with the baseline's midnight state
    rows = c["day_row"]
    months = torch.as_tensor(b["month"].to_numpy())[rows]
    assert bool((months == 7).all())
    july = {r for (m, d), r in days.items() if m == 7 and r >= 48}
    assert set(rows.tolist()) == july
    T_init = torch.as_tensor(b[[f"T_{i}" for i in range(1, 6)]].to_numpy())[rows - 1]
    torch.testing.assert_close(c["T_init"].double(), T_init, atol=1e-5, rtol=0)


def test_train_mode_reproducible_and_noise(make_env):
    a = make_env(8, seed=5)
    b_ = make_env(8, seed=5)
    c = make_env(8, seed=6)
    ra, rb, rc = a.reset(), b_.reset(), c.reset()
    assert torch.equal(ra["observation"], rb["observation"])
    assert not torch.equal(ra["observation"], rc["observation"])
    a.set_seed(99)
    b_.set_seed(99)
    assert torch.equal(a.reset()["observation"], b_.reset()["observation"])
    noisy = make_env(4096, seed=1, init_noise_std=0.5)
    cases = noisy.sample_cases(4096)
    base = noisy.cases_to_td([EpisodeSpec(7, 1)])["T_init"]  # any day: compare to its own baseline
    clean = noisy._core.T_init_row[cases["day_row"] - 1]
    diff = cases["T_init"] - clean
    assert abs(diff.std().item() - 0.5) < 0.02 and abs(diff.mean().item()) < 0.02
    assert base.shape == (1, 5)


def test_other_train_months(make_env, building_data):
    ds, _ = building_data
    env = make_env(1, train_months=(8,))
    rows = env.sample_cases(500)["day_row"]
    months = torch.as_tensor(ds.baseline["month"].to_numpy())[rows]
    assert bool((months == 8).all())


# ----------------------------------------------------------------------------- eval mode
def test_evaluation_mode_determinism_and_tiling(make_env):
    cases = evaluation_cases()
    assert len(cases) == 20
    pol_w = torch.randn(108, 6, generator=torch.Generator().manual_seed(0)) * 0.3

    def policy(obs):
        return torch.tanh(obs @ pol_w.to(obs.dtype))

    e1 = make_env(20, mode="eval", cases=cases, seed=1)
    e2 = make_env(40, mode="eval", cases=cases, seed=2)  # multiple: entry b runs case b % 20
    r1, r2 = e1.evaluate_policy(policy), e2.evaluate_policy(policy)
    assert torch.equal(r1["cost"], r2["cost"][:20]) and torch.equal(r1["cost"], r2["cost"][20:])
    assert torch.equal(r1["cost"], e1.evaluate_policy(policy)["cost"])
    assert not torch.equal(r1["cost"][0::2], r1["cost"][1::2])  # DR changes the cost
    # stored rollouts: identical between envs and across resets
    td_policy = lambda td: td.set("action", policy(td["observation"]))  # noqa: E731
    ro1 = e1.rollout(288, td_policy)
    ro1b = e1.rollout(288, td_policy)
    assert torch.equal(ro1["next", "reward"], ro1b["next", "reward"])
    got, want = e1.episode_spec(3), cases[3]
    assert (got.month, got.day, got.dr.start, got.dr.duration) == (
        want.month,
        want.day,
        want.dr.start,
        want.dr.duration,
    )
    assert got.dr.p_limit == pytest.approx(want.dr.p_limit, rel=1e-6)
    # lean path == stored path
    torch.testing.assert_close(ro1["next", "cost"].sum(1), r1["cost"], rtol=1e-5, atol=1e-3)
    torch.testing.assert_close(ro1["next", "reward"].sum((1, 2)), r1["return"], rtol=1e-5, atol=1e-3)
    for k in ("discomfort", "energy", "dr_violation"):
        torch.testing.assert_close(ro1["next", k].sum(1), r1[k], rtol=1e-5, atol=1e-3)
    torch.testing.assert_close(ro1["next", "power"].max(1).values, r1["peak_power"])


def test_lean_path_equals_stored_rollout_float64(make_env):
    env = make_env(6, dtype=torch.float64, seed=4)
    cases = env.sample_cases(6)
    pol_w = torch.randn(108, 6, generator=torch.Generator().manual_seed(1), dtype=torch.float64)

    def policy(obs):
        return torch.tanh(obs @ pol_w) * 1.3  # also exercises clipping

    lean = env.evaluate_policy(policy, cases)
    ro = env.rollout(
        288, lambda td: td.set("action", policy(td["observation"])), auto_reset=False, tensordict=env.reset(cases)
    )
    torch.testing.assert_close(ro["next", "cost"].sum(1), lean["cost"], rtol=1e-12, atol=1e-9)
    torch.testing.assert_close(ro["next", "reward"].sum((1, 2)), lean["return"], rtol=1e-12, atol=1e-9)
    # lean path does not touch the stepping state
    state = env._T.clone()
    env.evaluate_policy(policy, cases)
    assert torch.equal(state, env._T)


def test_eval_mode_validation(make_env):
    with pytest.raises(ValueError, match="multiple"):
        make_env(3, mode="eval", cases=CASES)
    with pytest.raises(ValueError, match="needs cases"):
        make_env(3, mode="eval")
    with pytest.raises(KeyError, match="not a usable day"):
        make_env(1, mode="eval", cases=[EpisodeSpec(1, 15)])
    env = make_env(2)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(TensorDict({"action": torch.zeros(2, 6)}, [2]))
    with pytest.raises(KeyError, match="lacks keys"):
        env.reset(TensorDict({"day_row": torch.tensor([300, 600])}, [2]))


# ----------------------------------------------------------------------------- resets
def test_sub_batch_reset(make_env):
    ref = make_env(4, seed=3)
    env = make_env(4, seed=3)
    pol = lambda td: td.set("action", torch.tanh(td["observation"][:, :6]))  # noqa: E731
    ref_ro = ref.rollout(20, pol)
    ro = env.rollout(10, pol)
    td = ro[:, -1]["next"].clone()
    before = td.clone()
    mask = torch.tensor([True, False, True, False]).unsqueeze(-1)
    td["_reset"] = mask
    out = env.reset(td)
    m = mask.squeeze(-1)
    assert out["step_of_day"].tolist() == [0, 10, 0, 10]
    assert torch.equal(out["observation"][~m], before["observation"][~m])
    assert not bool(out["done"].any())
    # the reset entries start fresh episodes from their midnight state
    T0 = env._core.T_init_row[env._ep.row0 - 1]
    torch.testing.assert_close(out["T_zone"][m], T0[m])
    # the others go on exactly as if nothing happened
    ro2 = env.rollout(10, pol, auto_reset=False, tensordict=out)
    torch.testing.assert_close(ro2["next", "observation"][~m][:, -1], ref_ro["next", "observation"][~m][:, -1])
    assert ro2["next", "step_of_day"][:, -1].tolist() == [10, 20, 10, 20]


def test_lean_lockstep_path_equals_the_general_one_to_the_bit(make_env):
    """A lean env (``physical_pieces=False``) whose episodes are in lockstep steps and
    observes through the scalar-step fast path; the physical env always through the
    per-episode one. Same draws, same actions: bit-equal observations and costs, also
    after a sub-batch reset takes the lean env out of lockstep."""
    envs = [make_env(4, seed=5), make_env(4, seed=5, physical_pieces=False)]
    pol = lambda td: td.set("action", torch.tanh(td["observation"][:, 6:12] * 3))  # noqa: E731
    outs = [e.rollout(30, pol) for e in envs]
    mask = torch.tensor([False, True, True, False]).unsqueeze(-1)
    for i, e in enumerate(envs):
        td = outs[i][:, -1]["next"].clone().set("_reset", mask)
        outs[i] = (outs[i], e.rollout(40, pol, auto_reset=False, tensordict=e.reset(td)))
    assert envs[1]._t_common is None and outs[1][1]["next", "step_of_day"][:, -1].tolist() == [70, 40, 40, 70]
    for a, b in zip(outs[0], outs[1]):
        for k in ("observation", ("next", "observation"), ("next", "cost"), ("next", "dr_violation")):
            assert torch.equal(a[k], b[k]), k


def test_pinned_and_partial_pinned_reset(make_env):
    env = make_env(3, dtype=torch.float64)
    specs = [EpisodeSpec(7, 5), EpisodeSpec(7, 6, DR_EVENT), EpisodeSpec(8, 2)]
    cases = env.cases_to_td(specs)
    td0 = env.reset(cases)
    assert [env.episode_spec(i) for i in range(3)] == specs
    zero = lambda td: td.set("action", torch.zeros(3, 6, dtype=torch.float64))  # noqa: E731
    last = env.rollout(5, zero, auto_reset=False, tensordict=td0)[:, -1]["next"].clone()
    # TorchRL convention: a partial reset gets the latest data (it pads missing keys with 0)
    new = last.update(env.cases_to_td([EpisodeSpec(7, 20)] * 3))
    new["_reset"] = torch.tensor([[False], [True], [False]])
    out = env.reset(new)
    assert [env.episode_spec(i) for i in range(3)] == [specs[0], EpisodeSpec(7, 20), specs[2]]
    assert out["step_of_day"].tolist() == [5, 0, 5]
    # eval mode: a partial reset restarts the entry's own case
    ev = make_env(2, mode="eval", cases=specs[:2])
    last = ev.rollout(3, lambda td: td.set("action", torch.zeros(2, 6)))[:, -1]["next"].clone()
    last["_reset"] = torch.tensor([[True], [False]])
    td = ev.reset(last)
    assert td["step_of_day"].tolist() == [0, 3] and ev.episode_spec(0) == specs[0]


def test_common_random_numbers_cases_pin_pairs(make_env):
    """sample_cases + evaluate_policy: the same cases give the same episodes (ES antithetic pairs)."""
    env = make_env(8, seed=0, init_noise_std=0.3)
    half = env.sample_cases(4, torch.Generator().manual_seed(7))
    paired = torch.cat([half, half])  # pair (i, i+4) share day, DR and noisy initial state
    pol = lambda obs: torch.zeros(obs.shape[0], 6)  # noqa: E731
    r = env.evaluate_policy(pol, paired)
    assert torch.equal(r["cost"][:4], r["cost"][4:])
    again = env.sample_cases(4, torch.Generator().manual_seed(7))
    assert all(torch.equal(half[k], again[k]) for k in half.keys())


def test_auto_reset_draws_fresh_days(make_env):
    env = make_env(3, seed=8)
    ro = env.rollout(300, lambda td: td.set("action", torch.zeros(3, 6)), break_when_any_done=False)
    steps = ro["step_of_day"]
    assert steps[:, 288].tolist() == [0, 0, 0] and steps[:, 299].tolist() == [11, 11, 11]
    first = (ro["month"][:, 0], ro["day"][:, 0], ro["p_bar"][:, 150])
    second = (ro["month"][:, 290], ro["day"][:, 290], ro["p_bar"][:, 290])
    # with 31 days and random DR, all three entries repeating exactly is essentially impossible
    assert not (torch.equal(first[1], second[1]) and torch.equal(first[0], second[0]))


def test_step_after_done_raises(make_env):
    env = make_env(2)
    td = env.rollout(288, lambda td: td.set("action", torch.zeros(2, 6)))[:, -1]["next"].clone()
    td["action"] = torch.zeros(2, 6)
    with pytest.raises(RuntimeError, match="finished"):
        env.step(td)


# ----------------------------------------------------------------------------- actions
def test_clipping_of_out_of_bound_actions(make_env):
    env = make_env(2, mode="eval", cases=CASES[:2], dtype=torch.float64)
    td = env.reset()
    td["action"] = torch.tensor(
        [[5.0, -5.0, 1.5, -1.2, 0.0, 9.0], [-3.0, 3.0, 1.0, -1.0, 0.5, -9.0]], dtype=torch.float64
    )
    nxt = env.step(td)["next"]
    ap = nxt["action_physical"]
    lo, hi = torch.tensor(C.ACTION_LOW, dtype=torch.float64), torch.tensor(C.ACTION_HIGH, dtype=torch.float64)
    torch.testing.assert_close(
        ap[0], torch.stack([hi[0], lo[1], hi[2], lo[3], (lo[4] + hi[4]) / 2, hi[5]]), rtol=0, atol=1e-12
    )
    torch.testing.assert_close(
        ap[1], torch.stack([lo[0], hi[1], hi[2], lo[3], lo[4] + 0.75 * (hi[4] - lo[4]), lo[5]]), rtol=0, atol=1e-12
    )
    assert bool((ap >= lo).all() and (ap <= hi).all())
    env2 = make_env(2, mode="eval", cases=CASES[:2], dtype=torch.float64)
    td2 = env2.reset()
    td2["action"] = td["action"].clamp(-1, 1)
    nxt2 = env2.step(td2)["next"]
    assert torch.equal(nxt["T_zone"], nxt2["T_zone"]) and torch.equal(nxt["reward"], nxt2["reward"])


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nan_inf_actions_raise_naming_entries(make_env, bad):
    env = make_env(5)
    td = env.reset()
    a = torch.zeros(5, 6)
    a[3, 2] = bad
    td["action"] = a
    with pytest.raises(ValueError, match=r"batch entries \[3\]") as ei:
        env.step(td)
    assert str(bad) in str(ei.value) or ("inf" in str(ei.value) and math.isinf(bad))
    with pytest.raises(ValueError, match=r"batch entries \[1, 4\]"):

        def pol(obs):
            out = torch.zeros(obs.shape[0], 6)
            out[[1, 4], 0] = bad
            return out

        env.evaluate_policy(pol)


# ----------------------------------------------------------------------------- specs, info, controllers
@pytest.mark.parametrize("B", [1, 7, 64])
def test_check_env_specs_several_batch_sizes(make_env, B):
    check_env_specs(make_env(B, seed=B))
    check_env_specs(make_env(B, physical_pieces=False))
    check_env_specs(make_env(B, dtype=torch.float64))


def test_check_env_specs_eval_mode(make_env):
    check_env_specs(make_env(4, mode="eval", cases=CASES))


def test_info_keys_present_and_shaped(make_env):
    env = make_env(3)
    ro = env.rollout(4, lambda td: td.set("action", torch.zeros(3, 6)))
    for k in INFO_KEYS:
        want = (3, 4, 6) if k == "action_physical" else (3, 4)
        assert ro["next", k].shape == want, k
        assert ro[k].shape == want  # zeros after reset / previous step's values at the root
    assert ro["next", "reward"].shape == (3, 4, 1) and ro["next", "done"].shape == (3, 4, 1)
    torch.testing.assert_close(ro["next", "energy"], ro["next", "power"] * C.DT_HOURS)
    assert bool((ro[:, 0]["cost"] == 0).all())
    assert not bool(ro["next", "truncated"].any())


def test_controller_obs_and_exogenous_forecast(make_env, building_data):
    ds, _ = building_data
    b, days = baseline_frame(ds)
    env = make_env(2, mode="eval", cases=CASES[:2], dtype=torch.float64)
    td = env.reset()
    obs = controller_obs(td)
    r0 = days[(8, 3)]
    assert obs[1]["step_of_day"] == 0 and obs[1]["hour"] == 0.0 and (obs[1]["month"], obs[1]["day"]) == (8, 3)
    assert obs[0]["weekday"] == bool(b["weekday"].iat[r0])
    assert obs[0]["T_out"] == pytest.approx(float(b["T_out"].iat[r0 - 1]))
    np.testing.assert_allclose(obs[0]["T"], b[[f"T_{i}" for i in range(1, 6)]].to_numpy()[r0 - 1])
    # physical_pieces=False: controller_obs recovers the pieces from the normalized vector
    lean = make_env(2, mode="eval", cases=CASES[:2], dtype=torch.float64, physical_pieces=False)
    obs2 = controller_obs(lean.reset())
    np.testing.assert_allclose(obs2[0]["T"], obs[0]["T"], atol=1e-12)
    assert obs2[0]["T_out"] == pytest.approx(obs[0]["T_out"], abs=1e-12)
    ex = env.episode_exogenous(1)
    assert ex["spec"] == CASES[1] and ex["row"] == r0
    np.testing.assert_allclose(ex["T_out"], b["T_out"].to_numpy()[r0 : r0 + 288])
    np.testing.assert_allclose(
        ex["Q_solar"], b[[f"Q_solar_{i}" for i in range(1, 6)]].to_numpy()[r0 : r0 + 288], atol=1e-6
    )
    np.testing.assert_allclose(ex["Q_int"], b[[f"Q_int_{i}" for i in range(1, 6)]].to_numpy()[r0 : r0 + 288], atol=1e-6)
    np.testing.assert_allclose(ex["p_bar"], p_bar_series(DR_EVENT))
    assert ex["dr_mask"].sum() == DR_EVENT.duration and ex["weights"].shape == (288, 3)
    np.testing.assert_allclose(ex["T_init"], obs[1]["T"])
    ro = env.rollout(288, lambda td: td.set("action", torch.zeros(2, 6, dtype=torch.float64)))
    np.testing.assert_allclose(ex["comfort_low"], ro["next", "comfort_low"][1].numpy())
    np.testing.assert_allclose(ex["weights"], ro["weights"][1].numpy())
    # forecast for an explicit case, without resetting
    ex2 = env.episode_exogenous(0, env.cases_to_td([EpisodeSpec(7, 9)]))
    assert (ex2["month"], ex2["day"]) == (7, 9)


def test_cases_to_td_module_function(building_dataset):
    td = cases_to_td(evaluation_cases(), building_dataset)
    assert td.batch_size == torch.Size([20])
    assert set(td.keys()) >= {"day_row", "dr_start", "dr_duration", "dr_limit", "T_init"}
    assert td["dr_duration"][0::2].eq(0).all() and td["dr_duration"][1::2].gt(0).all()
    assert td["dr_limit"][0::2].eq(80.0).all()


def test_collector_runs_on_env(make_env):
    from torchrl.collectors import Collector

    env = make_env(8, seed=0)
    col = Collector(env, None, frames_per_batch=8 * 16, total_frames=8 * 32)
    n = 0
    for batch in col:
        assert batch.batch_size == torch.Size([8, 16])
        assert ("next", "cost") in batch.keys(True)
        n += batch.numel()
    col.shutdown()
    assert n == 8 * 32
