"""The shared policy module (SPEC §4): architecture, action mapping, ES→PPO weight transfer."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.actions import to_physical
from torchrl_bldg.modules import HIDDEN_SIZES, PolicyMLP, copy_es_weights, deterministic_actor


def manual_forward(net: PolicyMLP, x: torch.Tensor) -> torch.Tensor:
    h = x
    for k, lin in enumerate(net.layers):
        h = h @ lin.weight.t() + lin.bias
        if k < len(net.layers) - 1:
            h = torch.tanh(h)
    return h


def test_paper_architecture_and_activations():
    net = PolicyMLP(seed=0)
    sizes = [(lin.in_features, lin.out_features) for lin in net.layers]
    assert sizes == list(zip((108, *HIDDEN_SIZES), (*HIDDEN_SIZES, 6)))
    assert HIDDEN_SIZES == (256, 128, 128, 64, 64, 32, 16)
    x = torch.randn(7, 108)
    torch.testing.assert_close(net(x), manual_forward(net, x))
    # linear output: scaling the last layer scales the output (no squashing)
    with torch.no_grad():
        net.layers[-1].weight.mul_(1000.0)
        net.layers[-1].bias.fill_(5.0)
    assert net(x).abs().max() > 1.5
    assert net.num_parameters() == sum(i * o + o for i, o in sizes)


def test_normc_init_and_seeding():
    a, b = PolicyMLP(seed=3), PolicyMLP(seed=3)
    state = torch.random.get_rng_state()
    c = PolicyMLP(seed=4)
    assert torch.equal(torch.random.get_rng_state(), state), "seeded init must not touch the global RNG"
    for la, lb, lc in zip(a.layers, b.layers, c.layers):
        assert torch.equal(la.weight, lb.weight)
        assert not torch.equal(la.weight, lc.weight)
        assert torch.all(la.bias == 0)
    norms = [lin.weight.norm(dim=1) for lin in a.layers]
    for n in norms[:-1]:
        torch.testing.assert_close(n, torch.ones_like(n))
    torch.testing.assert_close(norms[-1], torch.full_like(norms[-1], 0.01))


def test_act_clips_and_maps_to_physical_bounds():
    net = PolicyMLP(seed=0)
    with torch.no_grad():
        net.layers[-1].bias.copy_(torch.tensor([5.0, -5.0, 0.0, 0.5, -0.5, 3.0]))
    x = torch.randn(11, 108)
    a = net.act(x)
    assert a.shape == (11, 6) and a.min() >= -1 and a.max() <= 1
    assert torch.all(a[:, 0] == 1.0) and torch.all(a[:, 1] == -1.0)
    phys = net.physical_action(x)
    torch.testing.assert_close(phys, to_physical(a))
    low, high = torch.tensor(C.ACTION_LOW), torch.tensor(C.ACTION_HIGH)
    assert torch.all(phys >= low - 1e-6) and torch.all(phys <= high + 1e-6)
    torch.testing.assert_close(phys[:, 0], torch.full((11,), C.M_DOT_MAX[0]))
    torch.testing.assert_close(phys[:, 5], torch.full((11,), C.T_DA_MAX))


def test_config_roundtrip_and_validation():
    net = PolicyMLP(out_dim=12, hidden=(32, 16), seed=1)
    clone = PolicyMLP.from_config(net.config())
    clone.load_state_dict(net.state_dict())
    x = torch.randn(3, 108)
    torch.testing.assert_close(clone(x), net(x))
    with pytest.raises(ValueError, match="unknown"):
        PolicyMLP.from_config({**net.config(), "activation": "relu"})
    with pytest.raises(ValueError):
        PolicyMLP(out_dim=0)


def test_es_weights_transfer_into_ppo_and_value_nets():
    es = PolicyMLP(out_dim=6, seed=0)
    ppo = PolicyMLP(out_dim=12, seed=1)
    value = PolicyMLP(out_dim=1, seed=2)
    scale_rows = ppo.layers[-1].weight[6:].clone()
    # same parameter names by construction
    assert set(es.state_dict()) == set(ppo.state_dict()) == set(value.state_dict())
    copy_es_weights(es, ppo)
    copy_es_weights(es, value)
    x = torch.randn(5, 108)
    torch.testing.assert_close(ppo(x)[:, :6], es(x))
    assert torch.equal(ppo.layers[-1].weight[6:], scale_rows), "scale part must keep its own init"
    torch.testing.assert_close(value.hidden_features(x), es.hidden_features(x))
    assert value(x).shape == (5, 1)


def test_loc_scale_network_of_a_torchrl_actor():
    from tensordict import TensorDict
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import ProbabilisticActor, TanhNormal

    es = PolicyMLP(out_dim=6, seed=0)
    net = copy_es_weights(es, PolicyMLP(out_dim=12, seed=1))
    module = TensorDictModule(nn.Sequential(net, NormalParamExtractor()), in_keys=["observation"], out_keys=["loc", "scale"])
    actor = ProbabilisticActor(module, in_keys=["loc", "scale"], distribution_class=TanhNormal, return_log_prob=True)
    td = actor(TensorDict({"observation": torch.randn(4, 108)}, batch_size=[4]))
    assert td["action"].shape == (4, 6)
    assert td["action"].abs().max() <= 1.0
    torch.testing.assert_close(td["loc"], es(td["observation"]))
    assert torch.all(td["scale"] > 0)


def test_deterministic_actor_module():
    from tensordict import TensorDict

    net = PolicyMLP(seed=0)
    mod = deterministic_actor(net)
    td = mod(TensorDict({"observation": torch.randn(3, 108)}, batch_size=[3]))
    torch.testing.assert_close(td["action"], net.act(td["observation"]))


def test_perturbed_forward_equals_explicitly_perturbed_weights():
    net = PolicyMLP(hidden=(8, 4), seed=0)
    x = torch.randn(5, 108)
    for rank in (1, 3):
        factors, ref = [], PolicyMLP(hidden=(8, 4), seed=0)
        for (o, i), lin in zip(net.layer_shapes(), ref.layers):
            U, V, v = torch.randn(o, rank) * 0.1, torch.randn(i, rank), torch.randn(rank)
            with torch.no_grad():
                lin.weight += U @ V.t()
                lin.bias += U @ v
            factors.append((U[:, 0], V[:, 0], v[0]) if rank == 1 else (U, V, v))
        torch.testing.assert_close(net.perturbed_forward(x, factors), ref(x))
    zeros = [(torch.zeros(o), torch.randn(i), torch.randn(())) for o, i in net.layer_shapes()]
    torch.testing.assert_close(net.perturbed_forward(x, zeros), net(x))
