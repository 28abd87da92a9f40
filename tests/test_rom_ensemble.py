"""The ROM ensemble of the generator (torchrl_bldg.generation.ensemble; issue "Controllers that hold on the real
plant" §1).

On the synthetic building with 0.1 K of measurement noise on the recorded temperatures (so
fits on different days differ, as on the plant data) and a few LM iterations per member:
members are stable, differ from each other and are the fits of the days their meta records;
a member whose fit is unstable or fails is left out and reported; fewer than 2 survivors is an
error; ``--ensemble`` writes a file that ``load_rom_ensemble`` reads back and the fit report
lists every member's per-zone free-run RMSE.
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.rom import ARXParams, load_rom_ensemble
from torchrl_bldg.building.sysid import Signals, fit_arx
from torchrl_bldg.building.sysid_oe import OEFitInfo, fit_arx_oe
from torchrl_bldg.data.dataset import BuildingDataset, day_index
from torchrl_bldg.generation import ensemble as ens
from torchrl_bldg.generation import responses
from torchrl_bldg.generation.fitting import TRAIN_MONTH, max_spectral_radius
from torchrl_bldg.generation.generate import main
from torchrl_bldg.generation.synthetic import synthetic_rom, write_synthetic_dataset

ITERS = 3  # LM iterations per member: enough to move every member off its least-squares start


@pytest.fixture(scope="module")
def noisy(tmp_path_factory) -> BuildingDataset:
    ds, _ = write_synthetic_dataset(tmp_path_factory.mktemp("noisy_synthetic"), seed=0, noise_K=0.1)
    return ds


def _fake_info() -> OEFitInfo:
    return OEFitInfo(iterations=0, converged=True, cost_initial=0.0, cost_final=0.0, wall_s=0.0)


def test_resampling_is_seeded_per_draw_and_stays_in_july(noisy):
    a = ens.resample_days(noisy, 3, seed=5)
    assert a == ens.resample_days(noisy, 3, seed=5)
    assert ens.resample_days(noisy, 2, seed=5) == a[:2]  # draw k does not depend on N
    assert a != ens.resample_days(noisy, 3, seed=6)
    july = {run: [d for d in day_index(getattr(noisy, run)) if d[0] == TRAIN_MONTH] for run in ens.RUNS}
    for draw in a:
        for run in ens.RUNS:
            assert len(draw[run]) == len(july[run]) == 31  # as many days as the run has, with repeats
            assert set(draw[run]) <= set(july[run]) and len(set(draw[run])) < 31
    assert a[0] != a[1]


def test_members_are_stable_differ_and_are_fitted_on_their_recorded_days(noisy):
    e = ens.fit_ensemble(noisy, 3, seed=0, max_iter=ITERS, progress=False)
    assert len(e.members) == 3 and not e.left_out
    for p in e.members:
        assert max_spectral_radius(p) < 1.0
        assert p.meta["method"] == ens.ENSEMBLE_METHOD and p.meta["seed"] == 0
        assert len(p.metrics["free_run_24h_rmse_K"]) == C.N_ZONES
    for i in range(3):
        for j in range(i + 1, 3):
            assert np.abs(e.members[i].b - e.members[j].b).max() > 1e-5
            assert np.abs(e.members[i].a - e.members[j].a).max() > 1e-6
    assert [m["draw"] for m in e.meta["members"]] == [0, 1, 2]
    # refit member 1 from the days its meta records: the same parameters
    p = e.members[1]
    days = {run: [tuple(int(x) for x in s.split("-")) for s in p.meta["days"][run]] for run in ens.RUNS}
    assert e.meta["members"][1]["days"] == p.meta["days"]
    sig = {run: Signals.from_trace(getattr(noisy, run)) for run in ens.RUNS}
    di = {run: day_index(getattr(noisy, run)) for run in ens.RUNS}
    starts = {run: [di[run][d] for d in days[run]] for run in ens.RUNS}
    rows = np.concatenate([np.arange(r, r + C.STEPS_PER_DAY) for r in starts["excitation"]])
    init = fit_arx(sig["excitation"], rows)
    ref, _ = fit_arx_oe(
        [(sig["excitation"], starts["excitation"]), (sig["baseline"], starts["baseline"])], init, max_iter=ITERS
    )
    for name in ("a", "b", "offset"):
        np.testing.assert_allclose(getattr(p, name), getattr(ref, name), rtol=1e-12, atol=1e-13)
    # and not the fit of all the days
    full = fit_arx(sig["excitation"], np.flatnonzero(noisy.excitation["month"].to_numpy() == TRAIN_MONTH))
    assert np.abs(init.a - full.a).max() > 1e-6


def test_unstable_and_failed_members_are_left_out_and_reported(noisy, monkeypatch):
    calls = []

    def fake(runs, init, **kw):
        k = len(calls)
        calls.append(k)
        if k == 1:  # draw 1: an integrating zone (|a| > 1): spectral radius > 1
            return ARXParams(np.full((5, 1), 1.02), init.b, init.offset), _fake_info()
        if k == 2:
            raise FloatingPointError("the fit diverged")
        return init, _fake_info()

    monkeypatch.setattr(ens, "fit_arx_oe", fake)
    e = ens.fit_ensemble(noisy, 4, seed=0, progress=False)
    assert [p.meta["draw"] for p in e.members] == [0, 3]
    status = {f.draw: (f.status, f.reason) for f in e.fits}
    assert status[1][0] == "unstable" and "spectral radius" in status[1][1] and ">= 1" in status[1][1]
    assert status[2] == ("fit failed", "FloatingPointError: the fit diverged")
    assert [(x["draw"], x["status"]) for x in e.meta["left_out"]] == [(1, "unstable"), (2, "fit failed")]
    assert all(len(x["days"]["excitation"]) == 31 for x in e.meta["left_out"])  # their days are on record too
    assert e.meta["n_requested"] == 4 and e.meta["n_members"] == 2
    text = "\n".join(ens.report_lines(e, scored_rom(noisy), responses.operating_point(noisy)))
    assert "- draw 1: unstable" in text and "- draw 2: fit failed — FloatingPointError: the fit diverged" in text
    assert "2 of 4 members written" in text


def scored_rom(ds) -> ARXParams:
    """The synthetic ROM with its scores on ``ds`` (the report's "shipped" row)."""
    from torchrl_bldg.generation.fitting import score

    p = synthetic_rom()
    p.metrics, _ = score(p, ds)
    p.metrics["method"] = "synthetic"
    return p


def test_fewer_than_two_survivors_is_an_error(noisy, monkeypatch):
    calls = []

    def fake(runs, init, **kw):
        calls.append(1)
        if len(calls) == 1:
            return init, _fake_info()
        return ARXParams(np.full((5, 1), 1.05), init.b, init.offset), _fake_info()

    monkeypatch.setattr(ens, "fit_arx_oe", fake)
    with pytest.raises(ens.EnsembleError, match=r"only 1 of 3 members survived.*draw 1: unstable.*draw 2: unstable"):
        ens.fit_ensemble(noisy, 3, seed=0, progress=False)
    with pytest.raises(ValueError, match="at least 2"):
        ens.fit_ensemble(noisy, 1, progress=False)
    with pytest.raises(ValueError, match="perturbation"):
        ens.fit_ensemble(noisy, 2, perturbation=-0.1, progress=False)


def test_perturbation_is_relative_seeded_and_keeps_zero_coefficients(noisy, monkeypatch):
    sig = Signals.from_trace(noisy.excitation)
    p = fit_arx(sig, np.flatnonzero(noisy.excitation["month"].to_numpy() == TRAIN_MONTH))
    assert p.b[4, 0, 2] == 0.0  # the windowless core zone's solar coefficient
    q = ens.perturb(p, 0.05, np.random.default_rng(0))
    nz = p.b != 0
    rel = np.abs(q.b - p.b)[nz] / np.abs(p.b)[nz]
    assert 0.02 < rel.mean() < 0.06  # E|N(0, 1)| * 0.05 ≈ 0.04
    assert np.all(q.b[~nz] == 0.0)
    np.testing.assert_array_equal(ens.perturb(p, 0.05, np.random.default_rng(0)).b, q.b)
    # a member's perturbation is drawn from its own seed: fit_member applies it on top of the fit
    monkeypatch.setattr(ens, "fit_arx_oe", lambda runs, init, **kw: (init, _fake_info()))
    draws = ens.resample_days(noisy, 2, seed=1)
    di = {run: day_index(getattr(noisy, run)) for run in ens.RUNS}
    sigs = {run: Signals.from_trace(getattr(noisy, run)) for run in ens.RUNS}

    def task(k, sigma):
        starts = {run: [di[run][d] for d in draws[k][run]] for run in ens.RUNS}
        return ens.MemberTask(k, 1, draws[k], sigs, starts, sigma, 5)

    plain, pert = ens.fit_member(task(1, 0.0)), ens.fit_member(task(1, 0.05))
    ref = ens.perturb(plain.params, 0.05, np.random.default_rng([1, 1, 1]))
    np.testing.assert_array_equal(pert.params.b, ref.b)
    np.testing.assert_array_equal(pert.params.offset, ref.offset)


def test_step_responses_of_a_decoupled_model():
    """One zone per zone, no coupling: gain and time constant in closed form."""
    b = np.zeros((5, 1, 8))
    b[:, 0, 0] = 0.05  # T_out
    b[:, 0, 1] = -0.01  # Q_hvac
    p = ARXParams(np.full((5, 1), 0.9), b, np.zeros(5))
    op = {"T_out": 30.0, "m_dot": np.full(5, 1.0), "T_da": 13.0, "Q_solar": np.zeros(5), "Q_int": np.zeros(5)}
    r = responses.step_responses(p, op)
    a_eff = 0.9 - 0.01 * 1.0  # a + b_hvac c_p ṁ
    np.testing.assert_allclose(r["gain_T_out"], 0.05 / (1 - a_eff), rtol=1e-9)
    tau = -C.DT_HOURS / np.log(a_eff)  # continuous-time equivalent; the step crossing is interpolated
    np.testing.assert_allclose(r["tau_T_out_h"], tau, rtol=0.03)
    # ṁ step: steady state T* = (0.05 T_out + 0.01 ṁ T_da) / (1 - 0.9 + 0.01 ṁ): finite difference
    T = lambda m: (0.05 * 30 + 0.01 * m * 13) / (0.1 + 0.01 * m)  # noqa: E731
    np.testing.assert_allclose(
        r["gain_m_dot"], (T(1.0 + responses.STEP_M_DOT) - T(1.0)) / responses.STEP_M_DOT, rtol=1e-9
    )
    assert np.all(r["gain_m_dot"] < 0) and np.all(r["tau_m_dot_h"] > 0)


def test_cli_ensemble_writes_a_file_load_rom_ensemble_reads_and_the_report_lists_every_member(noisy, tmp_path, capsys):
    folder = tmp_path / "site"
    shutil.copytree(noisy.folder, folder)
    argv = ["--fit-only", "--out", str(folder), "--rom-method", "ls", "--oe-max-iter", "2", "--no-progress"]
    assert main([*argv, "--ensemble", "2", "--seed", "3"]) == 0
    members, meta = load_rom_ensemble(folder / ens.ENSEMBLE_FILE)
    assert len(members) == 2 and meta["n_members"] == 2 and meta["seed"] == 3
    assert meta["method"] == ens.ENSEMBLE_METHOD and meta["max_iter"] == 2
    ds = BuildingDataset.load(folder)
    assert meta["dataset"]["traces_values_sha256"] == {
        run: ds.meta["traces"][run]["values_sha256"] for run in ("excitation", "baseline")
    }
    assert [m["days"] for m in meta["members"]] == [p.meta["days"] for p in members]
    assert [p.meta["draw"] for p in members] == [0, 1]
    report = (folder / "fit_report.md").read_text()
    assert "## ROM ensemble" in report and "not candidates" in report
    for j, p in enumerate(members):
        row = next(line for line in report.splitlines() if line.startswith(f"| {j} ({p.meta['draw']}) |"))
        for x in p.metrics["free_run_24h_rmse_K"]:
            assert f"| {x:.3f} |" in row
    for zone in C.ZONE_LABELS:  # the step-response spread, per zone: min / median / max [shipped]
        assert any(
            line.startswith(f"| {C.ZONE_LABELS.index(zone) + 1} ({zone}) |") and " / " in line and "[" in line
            for line in report.splitlines()
        )
    assert "ROM ensemble (OE fits)" not in capsys.readouterr().err  # --no-progress


def test_an_ensemble_file_left_from_earlier_is_kept_for_the_same_traces_and_removed_for_others(noisy, tmp_path):
    from torchrl_bldg.building.rom import save_rom_ensemble

    path = tmp_path / ens.ENSEMBLE_FILE
    assert ens.existing_ensemble_note(tmp_path, noisy) == (None, False)
    save_rom_ensemble([synthetic_rom(), synthetic_rom()], path, {"seed": 4, "dataset": ens.dataset_digests(noisy)})
    note, stale = ens.existing_ensemble_note(tmp_path, noisy)
    assert not stale and "2 members, seed 4" in note and "left as it is" in note
    other = ens.dataset_digests(noisy)
    other["traces_values_sha256"] = {"excitation": "0" * 64, "baseline": "1" * 64}
    save_rom_ensemble([synthetic_rom(), synthetic_rom()], path, {"dataset": other})
    note, stale = ens.existing_ensemble_note(tmp_path, noisy)
    assert stale and "other traces" in note
    path.write_text("{")
    assert ens.existing_ensemble_note(tmp_path, noisy)[1]


def test_cli_refuses_bad_ensemble_options(tmp_path):
    for bad in (["--ensemble", "1"], ["--ensemble", "-2"], ["--ensemble-perturbation", "-1"], ["--workers", "0"]):
        with pytest.raises(SystemExit):
            main(["--fit-only", "--out", str(tmp_path), *bad])
