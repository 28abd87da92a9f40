"""ARX ROM: torch vs numpy agreement, dtypes, batching, JSON round trip, validation."""

import json

import numpy as np
import pytest
import torch

from torchrl_bldg.building.rom import ARXModel, ARXParams, arx_step_numpy
from torchrl_bldg.data.dataset import load_rom


def random_inputs(rng, shape):
    return dict(
        T=rng.uniform(20, 28, shape + (5,)),
        m_dot=rng.uniform(0.22, 2.2, shape + (5,)),
        T_da=rng.uniform(10, 16, shape),
        T_out=rng.uniform(22, 35, shape),
        Q_solar=rng.uniform(0, 3, shape + (5,)),
        Q_int=rng.uniform(0, 3, shape + (5,)),
    )


@pytest.mark.parametrize("shape", [(), (7,), (3, 4)])
def test_torch_matches_numpy_first_order_rom(shape, first_order_rom):
    params = first_order_rom
    rng = np.random.default_rng(0)
    x = random_inputs(rng, shape)
    ref = arx_step_numpy(params, **x)
    m64 = ARXModel(params, dtype=torch.float64)
    out64 = m64(**{k: torch.as_tensor(v) for k, v in x.items()})
    assert out64.shape == shape + (5,)
    np.testing.assert_allclose(out64.numpy(), ref, rtol=0, atol=1e-12)
    m32 = ARXModel(params, dtype=torch.float32)
    out32 = m32(**{k: torch.as_tensor(v, dtype=torch.float32) for k, v in x.items()})
    assert out32.dtype == torch.float32
    np.testing.assert_allclose(out32.numpy(), ref, atol=2e-4)


def test_numpy_step_is_the_documented_equation():
    """One zone by hand: T1' = a T1 + b·[T_out, ṁ(T1-T_da), Qs, Qi, T2..T5] + offset."""
    rng = np.random.default_rng(1)
    a = rng.uniform(0.5, 0.9, (5, 1))
    b = rng.normal(0, 0.05, (5, 1, 8))
    off = rng.normal(0, 0.1, 5)
    p = ARXParams(a, b, off)
    x = random_inputs(rng, ())
    out = arx_step_numpy(p, **x)
    T = x["T"]
    u0 = [x["T_out"], x["m_dot"][0] * (T[0] - x["T_da"]), x["Q_solar"][0], x["Q_int"][0], *T[1:]]
    assert out[0] == pytest.approx(a[0, 0] * T[0] + float(np.dot(b[0, 0], u0)) + off[0], abs=1e-12)
    u4 = [x["T_out"], x["m_dot"][4] * (T[4] - x["T_da"]), x["Q_solar"][4], x["Q_int"][4], *T[:4]]
    assert out[4] == pytest.approx(a[4, 0] * T[4] + float(np.dot(b[4, 0], u4)) + off[4], abs=1e-12)


def test_json_round_trip_exact(tmp_path):
    p = load_rom()
    p.save(tmp_path / "rom.json")
    q = ARXParams.load(tmp_path / "rom.json")
    assert np.array_equal(p.a, q.a) and np.array_equal(p.b, q.b) and np.array_equal(p.offset, q.offset)
    assert q.metrics["free_run_24h_rmse_K"] == p.metrics["free_run_24h_rmse_K"]


def test_bad_parameters_rejected():
    with pytest.raises(ValueError, match="shapes"):
        ARXParams(np.ones((5, 1)), np.ones((5, 1, 7)), np.zeros(5))
    with pytest.raises(ValueError, match="NaN"):
        ARXParams(np.full((5, 1), np.nan), np.ones((5, 1, 8)), np.zeros(5))
    with pytest.raises(ValueError, match="n_a = n_b = 1"):
        ARXParams(np.ones((5, 2)), np.ones((5, 1, 8)), np.zeros(5)).first_order()


def test_shipped_rom_is_stable_and_physical():
    """The shipped ROM (any order) settles at every corner of the supply-flow box, and in steady
    state more cooling lowers and a warmer outdoor raises every zone's temperature (first order:
    the zone self-dynamics contract 0 < a < 1 and the signs of b_hvac, b_out themselves)."""
    from torchrl_bldg.generation.fitting import max_spectral_radius
    from torchrl_bldg.generation.responses import step_responses

    rom = load_rom()
    assert max_spectral_radius(rom) < 1.0
    op = {"T_out": 28.0, "m_dot": np.full(5, 1.0), "T_da": 13.0, "Q_solar": np.ones(5), "Q_int": np.ones(5)}
    r = step_responses(rom, op)
    assert np.all(r["gain_m_dot"] < 0) and np.all(r["gain_T_out"] > 0)
    if rom.n_a == rom.n_b == 1:
        p = rom.first_order()
        assert np.all((p["a"] > 0) & (p["a"] < 1))
        assert np.all(p["b_hvac"] < 0)
        assert np.all(p["b_out"] > 0)


def test_rom_numpy_is_the_numpy_step_and_matches_torch(first_order_rom):
    """The one numpy ROM step (RomNumpy) — batched, rollout, Jacobian — against ARXModel."""
    from torchrl_bldg.building.rom import RomNumpy

    rom = RomNumpy(first_order_rom)
    rng = np.random.default_rng(5)
    x = random_inputs(rng, (4, 3))
    ref = ARXModel(first_order_rom, dtype=torch.float64)(**{k: torch.as_tensor(v) for k, v in x.items()}).numpy()
    np.testing.assert_allclose(rom.step(**x), ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(arx_step_numpy(first_order_rom, **x), rom.step(**x))
    # rollout = repeated steps
    n = 20
    seq = random_inputs(rng, (n,))
    acts = np.concatenate([seq["m_dot"], seq["T_da"][:, None]], axis=1)
    states = rom.rollout(seq["T"][0], acts, seq["T_out"], seq["Q_solar"], seq["Q_int"])
    T = seq["T"][0]
    for k in range(n):
        T = ARXModel(first_order_rom, dtype=torch.float64)(
            *(
                torch.as_tensor(v)
                for v in (T, acts[k, :5], acts[k, 5], seq["T_out"][k], seq["Q_solar"][k], seq["Q_int"][k])
            )
        ).numpy()
        np.testing.assert_allclose(states[k + 1], T, atol=1e-11)
    # analytic Jacobian vs autograd of the torch model
    T0 = torch.as_tensor(x["T"][0, 0]).requires_grad_()
    m0 = torch.as_tensor(x["m_dot"][0, 0]).requires_grad_()
    d0 = torch.as_tensor(x["T_da"][0, 0]).requires_grad_()
    args = [torch.as_tensor(x[k][0, 0]) for k in ("T_out", "Q_solar", "Q_int")]
    f = lambda T_, m_, d_: ARXModel(first_order_rom, dtype=torch.float64)(T_, m_, d_, *args)  # noqa: E731
    J = torch.autograd.functional.jacobian(f, (T0, m0, d0))
    dT, dm, dda = rom.jacobian(x["T"][0, 0], x["m_dot"][0, 0], x["T_da"][0, 0])
    np.testing.assert_allclose(dT, J[0].numpy(), atol=1e-12)
    np.testing.assert_allclose(dm, J[1].numpy(), atol=1e-12)
    np.testing.assert_allclose(dda, J[2].numpy(), atol=1e-12)


# ----------------------------------------------------------------------------- ROM ensembles
def _members(params: ARXParams, n: int = 3) -> list[ARXParams]:
    out = []
    for k in range(n):
        b = params.b.copy()
        b[:, 0, 4:] *= 1.0 + 0.1 * k
        out.append(ARXParams(params.a * (1 - 0.01 * k), b, params.offset + 0.1 * k, metrics={"k": k}, meta={"seed": k}))
    return out


def test_ensemble_model_entry_k_equals_the_single_model_of_member_k(first_order_rom):
    from torchrl_bldg.building.rom import ARXEnsembleModel

    members = _members(first_order_rom, 4)
    rng = np.random.default_rng(3)
    x = {k: torch.as_tensor(v) for k, v in random_inputs(rng, (9,)).items()}
    idx = torch.tensor([0, 1, 2, 3, 3, 2, 1, 0, 2])
    ens = ARXEnsembleModel(members, dtype=torch.float64)
    out = ens.step(ens.gather(idx), **x)
    for i, k in enumerate(idx.tolist()):
        ref = ARXModel(members[k], dtype=torch.float64)(**{n: v[i] for n, v in x.items()})
        torch.testing.assert_close(out[i], ref, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="order n_a=2"):
        ARXEnsembleModel([ARXParams(np.ones((5, 2)), np.ones((5, 1, 8)), np.zeros(5))])


def test_ensemble_file_round_trips_exactly(building_rom, tmp_path):
    from torchrl_bldg.building.rom import load_rom_ensemble, members_digest, save_rom_ensemble

    members = _members(building_rom)
    meta = {"method": "bootstrap", "dataset_sha256": {"excitation": "ab" * 32}}
    digest = save_rom_ensemble(members, tmp_path / "rom_ensemble.json", meta)
    doc = json.loads((tmp_path / "rom_ensemble.json").read_text())
    assert doc["format"] == "torchrl_bldg.rom_ensemble" and doc["version"] == 1 and doc["n_members"] == 3
    assert doc["sha256"] == digest == members_digest(doc["members"]) and len(digest) == 64
    got, got_meta = load_rom_ensemble(tmp_path / "rom_ensemble.json")
    assert got_meta == meta and len(got) == 3
    for m, g in zip(members, got):
        assert np.array_equal(m.a, g.a) and np.array_equal(m.b, g.b) and np.array_equal(m.offset, g.offset)
        assert g.c_p == m.c_p and g.metrics == m.metrics and g.meta == m.meta
    assert save_rom_ensemble(got, tmp_path / "again.json", got_meta) == digest  # canonical: same digest


def _rewrite(path, edit) -> None:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize(
    "case, edit, message",
    [
        ("truncated", None, "not valid JSON"),
        ("edited", lambda d: d["members"][1]["a"][0].__setitem__(0, 0.5), "SHA-256 .* differs .*edited"),
        ("member added", lambda d: d["members"].append(d["members"][0]), "n_members=3 but holds 4"),
        ("no sha", lambda d: d.pop("sha256"), "SHA-256"),
        ("format", lambda d: d.__setitem__("format", "something else"), "not a ROM ensemble"),
        ("version", lambda d: d.__setitem__("version", 2), "format version 2"),
        ("no members", lambda d: d.update(members=[], n_members=0), "non-empty list"),
        ("meta", lambda d: d.__setitem__("meta", [1]), "'meta' must be an object"),
    ],
)
def test_ensemble_file_refuses_a_damaged_file_in_one_line(building_rom, tmp_path, case, edit, message):
    from torchrl_bldg.building.rom import load_rom_ensemble, save_rom_ensemble

    path = tmp_path / "rom_ensemble.json"
    save_rom_ensemble(_members(building_rom), path, {"m": 1})
    if edit is None:
        path.write_text(path.read_text()[: len(path.read_text()) // 2])
    else:
        _rewrite(path, edit)
    with pytest.raises(ValueError, match=message) as err:
        load_rom_ensemble(path)
    assert str(err.value).startswith(f"ROM ensemble file {path}: ") and "\n" not in str(err.value)


def test_ensemble_file_refuses_other_orders_and_input_layouts(first_order_rom, tmp_path):
    """Members of several orders or another input layout are refused even with a valid digest; one
    higher order throughout is a valid ensemble."""
    from torchrl_bldg.building.rom import load_rom_ensemble, members_digest, save_rom_ensemble

    path = tmp_path / "rom_ensemble.json"
    second = ARXParams(np.full((5, 2), 0.4), np.zeros((5, 1, 8)), np.zeros(5))
    with pytest.raises(ValueError, match="member 1 has order n_a=2"):
        save_rom_ensemble([first_order_rom, second], path)
    with pytest.raises(ValueError, match="no members"):
        save_rom_ensemble([], path)

    def with_digest(edit):
        def f(d):
            edit(d)
            d["sha256"] = members_digest(d["members"])

        return f

    for edit, message in [
        (
            lambda d: d["members"][0].update(n_a=2, a=[[0.4, 0.1]] * 5),
            "member 1 has order n_a=1, n_b=1; members must have n_a=2",
        ),
        (lambda d: d["members"][1].__setitem__("inputs", ["T_out"] * 8), "member 1 is not a valid ARX model.*inputs"),
        (lambda d: d["members"][1].pop("offset"), "member 1 is not a valid ARX model"),
    ]:
        save_rom_ensemble(_members(first_order_rom, 2), path)
        _rewrite(path, with_digest(edit))
        with pytest.raises(ValueError, match=message) as err:
            load_rom_ensemble(path)
        assert str(err.value).startswith(f"ROM ensemble file {path}: ") and "\n" not in str(err.value)
    with pytest.raises(FileNotFoundError, match="no ROM ensemble file"):
        load_rom_ensemble(tmp_path / "missing.json")
    save_rom_ensemble([second, second], path)
    assert [m.n_a for m in load_rom_ensemble(path)[0]] == [2, 2]
