"""The shared policy module (PROBLEM.md §4): architecture, action mapping, ES→PPO weight transfer."""

from __future__ import annotations

import pytest
import torch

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


def _saturating_es_policy() -> PolicyMLP:
    """An ES policy whose actions hit both bounds of the box on ordinary observations."""
    es = PolicyMLP(out_dim=6, seed=0)
    with torch.no_grad():
        es.layers[-1].weight.mul_(300.0)  # output ~ ±3 → many actions clipped at ±1
        es.layers[-1].bias.copy_(torch.tensor([0.0, 2.0, -2.0, 0.5, -0.5, 0.0]))
    return es


def test_deterministic_ppo_action_equals_es_action():
    """The warm-started PPO actor acts exactly like the ES policy (clamp(loc)), saturated actions included."""
    from tensordict import TensorDict
    from torchrl.envs import ExplorationType, set_exploration_type

    from torchrl_bldg.modules import make_ppo_actor_critic

    es = _saturating_es_policy()
    ac = make_ppo_actor_critic(es, init_std=0.1, seed=3)
    obs = torch.cat([torch.randn(256, 108), 5.0 * torch.randn(256, 108), torch.rand(256, 108) * 2 - 1])
    ref = es.act(obs)
    assert (ref.abs() == 1.0).float().mean() > 0.2, "the test must cover saturated actions"
    assert ((ref.abs() < 1.0) & (ref.abs() > 0.05)).float().mean() > 0.1, "and unsaturated ones"
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = ac.actor(TensorDict({"observation": obs}, batch_size=[obs.shape[0]]))
    # the actor's mode is the raw loc (not tanh(loc)); the env clips it to the box like ES's act
    torch.testing.assert_close(td["action"], es(obs), rtol=0, atol=0)
    torch.testing.assert_close(td["action"].clamp(-1, 1), ref, rtol=0, atol=0)
    torch.testing.assert_close(ac.act(obs), ref, rtol=0, atol=0)
    # the exploration scale is the configured sigma, not softplus-mapped ~1
    torch.testing.assert_close(td["scale"], torch.full_like(td["scale"], 0.1))
    # sampling explores around the ES action with that sigma
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        s = ac.actor(TensorDict({"observation": obs[:1].expand(20000, 108)}, batch_size=[20000]))
    with torch.no_grad():
        loc = es(obs[:1])
    assert abs(float((s["action"] - loc).std()) - 0.1) < 0.005
    lp = torch.distributions.Normal(loc, 0.1).log_prob(s["action"][:5]).sum(-1)
    torch.testing.assert_close(s["action_log_prob"][:5], lp)


def test_ppo_critic_is_es_hidden_layers_plus_fresh_head_and_pickles():
    import pickle

    from tensordict import TensorDict

    from torchrl_bldg.modules import PPOActorCritic, make_ppo_actor_critic

    es = _saturating_es_policy()
    ac = make_ppo_actor_critic(es, init_std=0.05, seed=1)
    x = torch.randn(9, 108)
    torch.testing.assert_close(ac.value_net.hidden_features(x), es.hidden_features(x))
    assert ac.value_net.layers[-1].weight.shape == (1, 16)
    assert not torch.equal(ac.value_net.layers[-1].weight, es.layers[-1].weight[:1])
    v = ac.critic(TensorDict({"observation": x}, batch_size=[9]))["state_value"]
    assert v.shape == (9, 1)
    # the critic trains separately from the actor: a value-head step leaves the action unchanged
    ac.value_net.layers[3].weight.data.add_(1.0)
    torch.testing.assert_close(ac.act(x), es.act(x))
    torch.testing.assert_close(ac.std(), torch.full((6,), 0.05))
    # picklable (multi-process collectors) with actor and critic sharing the module's parameters
    clone = pickle.loads(pickle.dumps(ac))
    assert clone.actor.module[0].module[0] is clone.loc_net
    torch.testing.assert_close(clone.act(x), ac.act(x))
    # config round trip
    rebuilt = PPOActorCritic.from_config(ac.config())
    rebuilt.load_state_dict(ac.state_dict())
    torch.testing.assert_close(rebuilt.act(x), ac.act(x))
    with pytest.raises(ValueError, match="unknown"):
        PPOActorCritic.from_config({**ac.config(), "tanh": True})
    with pytest.raises(ValueError, match="differs"):
        make_ppo_actor_critic(PolicyMLP(out_dim=6, hidden=(32, 16), seed=0)).load_es_policy(es)


def test_deterministic_actor_module():
    import pickle

    from tensordict import TensorDict

    net = PolicyMLP(seed=0)
    mod = deterministic_actor(net)
    td = mod(TensorDict({"observation": torch.randn(3, 108)}, batch_size=[3]))
    torch.testing.assert_close(td["action"], net.act(td["observation"]))
    clone = pickle.loads(pickle.dumps(mod))  # module-level class: picklable
    torch.testing.assert_close(clone(td.clone())["action"], td["action"])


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
