"""Ray backend: same centers as the local backend for the same seed; a killed actor is
restarted and its slice re-evaluated without losing the generation (local 2-actor cluster)."""

from __future__ import annotations

import functools

import pytest
import torch

from torchrl_bldg.es import ESConfig, OpenAIES
from torchrl_bldg.es.tasks import TrackingTask
from torchrl_bldg.modules import PolicyMLP

ray = pytest.importorskip("ray")

POLICY = dict(hidden=(32, 16), seed=0)
TASK = functools.partial(TrackingTask, episode_steps=6, seed=0)


def make_es(seed: int = 3) -> OpenAIES:
    return OpenAIES(PolicyMLP(**POLICY), ESConfig(population_size=11, episodes_per_member=2, seed=seed))


def flat(es: OpenAIES) -> torch.Tensor:
    return torch.cat([es.center.get(k).reshape(-1) for k in sorted(es.center.keys(True, True))])


@pytest.fixture(scope="module")
def backend():
    """A local 2-actor cluster shared by the tests (actors start once: ~10 s each)."""
    from torchrl_bldg.es.ray_backend import RayBackend

    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    b = RayBackend(make_es(), TASK, num_actors=2)
    yield b
    b.shutdown()
    ray.shutdown()


def run_local(generations: int) -> list[OpenAIES]:
    es, task = make_es(), TASK()
    for _ in range(generations):
        es.step(task)
    return es


def test_ray_matches_local_backend(backend):
    n_gen = 3
    local = run_local(n_gen)
    es = make_es()
    before = backend.stats.as_dict()
    assert backend.slices == [(0, 3), (3, 6)]
    for _ in range(n_gen):
        res = backend.evaluate(es)
        assert res.members == range(11) and res.fitness.shape == (11,)
        es.update(res.fitness, res.obs_sums)
    after = backend.stats.as_dict()
    torch.testing.assert_close(flat(es), flat(local), rtol=1e-5, atol=1e-6)
    assert es.generation == local.generation == n_gen
    # parameters crossed the wire once per actor (initial synchronization); afterwards the
    # replicas followed the driver from the scalar fitness alone (fingerprints matched)
    assert after["resyncs"] - before["resyncs"] == 2
    assert after["actor_failures"] == before["actor_failures"]


def test_killed_actor_is_restarted_and_its_slice_reevaluated(backend, tmp_path):
    from torchrl_bldg.es.ray_backend import FaultInjection

    n_gen = 3
    local = run_local(n_gen)
    es = make_es()
    flag = tmp_path / "crashed"
    ray.get(backend.actors[1].set_fault.remote(FaultInjection(worker=1, generation=1, flag_file=str(flag))))
    before = backend.stats.as_dict()
    pids_before = backend.actor_pids()
    for _ in range(n_gen):
        res = backend.evaluate(es)
        assert res.members == range(11)  # every member evaluated: no data lost
        es.update(res.fitness, res.obs_sums)
    pids_after = backend.actor_pids()
    after = backend.stats.as_dict()
    assert flag.exists(), "the fault was not injected"
    assert after["actor_failures"] - before["actor_failures"] == 1
    assert after["reevaluated_slices"] - before["reevaluated_slices"] == 1
    assert pids_after[0] == pids_before[0] and pids_after[1] != pids_before[1]  # restarted process
    assert after["resyncs"] - before["resyncs"] == 3  # 2 (new run) + the restarted replica
    torch.testing.assert_close(flat(es), flat(local), rtol=1e-5, atol=1e-6)


def test_ray_with_a_running_normalizer_matches_local(backend):
    """The actors' observation sums add up on the driver and reach the replicas with the fitness."""
    from torchrl_bldg.es.ray_backend import RayBackend

    def make() -> OpenAIES:
        return OpenAIES(PolicyMLP(**POLICY, obs_norm=True), ESConfig(population_size=11, episodes_per_member=2, seed=4))

    local, task = make(), TASK()
    for _ in range(3):
        local.step(task)
    es = make()
    b = RayBackend(es, TASK, num_actors=2, num_cpus_per_actor=0)  # beside the module backend's actors (2 CPUs)
    try:
        for _ in range(3):
            res = b.evaluate(es)
            es.update(res.fitness, res.obs_sums)
        assert b.stats.resyncs == 2  # after the first sync the replicas followed from fitness and sums alone
    finally:
        b.shutdown()
    torch.testing.assert_close(flat(es), flat(local), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(es.policy.obs_std, local.policy.obs_std, rtol=1e-6, atol=1e-7)
    assert (local.policy.obs_std != 1).any()
