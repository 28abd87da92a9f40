"""The ES population split over Ray actors (PROBLEM.md §4; Salimans et al. 2017, Algorithm 2).

Protocol
--------
Every actor holds a *replica* of the ES state (center θ, Adam m/v/t, generation) and its
own task (env). For generation ``g`` the driver sends each actor only integers and
scalars: ``(g, fingerprint, pair_lo, pair_hi, fitness of generation g-1)``. The actor

1. applies the update of generation ``g-1`` from those ``P`` scalar fitness values (the
   same deterministic computation as the driver: noise regenerated from seeds, elementwise
   Adam — bit-identical on every process);
2. checks that the hash of its state equals the driver's ``fingerprint``;
3. evaluates its pairs with the vmapped population forward on one batched rollout and
   returns their scalar fitness and per-episode sums.

Noise is regenerated from seeds on both sides and never shipped. The full state crosses
the wire only to (re)synchronize a replica: at start, after an actor restart, or if a
fingerprint ever disagrees (counted in :attr:`RayBackend.stats`).

Fault tolerance
---------------
Actors are created with ``max_restarts`` (default: unlimited). When an actor dies during a
generation, its pairs are re-evaluated — on the restarted actor once it is back (after a
resync), or on a fresh replacement actor if it cannot be restarted — while the other
slices' results are kept: the generation completes with every member evaluated exactly
once in the result. Because a slice's result depends only on ``(state, g, pairs)``, the
re-evaluation returns the same numbers.

``ray.init`` is called with ``address`` (``"auto"`` or ``"ray://…"`` for a real cluster)
when given, else a local cluster of ``num_actors × num_cpus_per_actor`` CPUs is started.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from ..modules.policy import PolicyMLP
from .core import EpisodicTask, ESConfig, OpenAIES, PopulationResult


@dataclass
class FaultInjection:
    """Test hook: actor ``worker`` exits its process while evaluating ``generation``.

    ``flag_file`` makes it happen once (it is created just before the crash).
    """

    worker: int
    generation: int
    flag_file: str


class ESWorker:
    """Ray actor body: a replica of the ES state plus a task (use via :class:`RayBackend`).

    Args:
        worker_id: index of the actor.
        policy_config: :meth:`PolicyMLP.config` of the network.
        es_config: :class:`ESConfig` as a dict.
        task_factory: picklable zero-argument callable building the task (e.g.
            ``functools.partial(BuildingEnv, batch_size=1, ...)``).
        num_threads: torch intra-op threads of the actor.
        fault: optional :class:`FaultInjection` (tests).
    """

    def __init__(
        self,
        worker_id: int,
        policy_config: dict[str, Any],
        es_config: dict[str, Any],
        task_factory: Callable[[], EpisodicTask],
        num_threads: int = 1,
        fault: FaultInjection | None = None,
    ) -> None:
        torch.set_num_threads(max(1, int(num_threads)))
        self.worker_id = int(worker_id)
        self.task = task_factory()
        self.es = OpenAIES(PolicyMLP.from_config(policy_config), ESConfig(**es_config))
        self.synced = False
        self.fault = fault
        self.updates_applied = 0

    def pid(self) -> int:
        return os.getpid()

    def set_fault(self, fault: FaultInjection | None) -> None:
        """Arm (or clear) the test fault hook of this actor process."""
        self.fault = fault

    def set_state(self, state: dict[str, Any]) -> str:
        """Replace the replica's state (resync); returns its fingerprint."""
        self.es.load_state_dict(state)
        self.synced = True
        return self.es.fingerprint()

    def run(
        self,
        generation: int,
        fingerprint: str,
        pair_lo: int,
        pair_hi: int,
        last_fitness: torch.Tensor | None,
        last_obs_sums: torch.Tensor | None = None,
    ) -> dict[str, Any]:
        """Follow the driver to ``generation`` (from scalars) and evaluate pairs ``[pair_lo, pair_hi)``.

        Returns ``{"status": "sync"}`` when the replica cannot reach the driver's state
        from the given scalars, else ``{"status": "ok", "fitness", "episodes", "env_steps"}``.
        """
        es = self.es
        if self.synced and es.generation == generation - 1 and last_fitness is not None:
            es.update(last_fitness, last_obs_sums)
            self.updates_applied += 1
        if not self.synced or es.generation != generation or es.fingerprint() != fingerprint:
            return {"status": "sync", "generation": es.generation}
        f = self.fault
        if (
            f is not None
            and f.worker == self.worker_id
            and f.generation == generation
            and not os.path.exists(f.flag_file)
        ):
            with open(f.flag_file, "w") as fh:
                fh.write(f"worker {self.worker_id} pid {os.getpid()} crashed at generation {generation}\n")
            os._exit(1)
        res = es.evaluate(self.task, (pair_lo, pair_hi), generation)
        return {
            "status": "ok",
            "fitness": res.fitness,
            "episodes": {k: v for k, v in res.episodes.items()},
            "env_steps": res.env_steps,
            "obs_sums": res.obs_sums,
            "updates_applied": self.updates_applied,
        }


@dataclass
class RayStats:
    """Counters of the Ray backend (cumulative)."""

    generations: int = 0
    resyncs: int = 0
    actor_failures: int = 0
    reevaluated_slices: int = 0
    replaced_actors: int = 0
    state_bytes_sent: int = 0
    events: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("events")
        return d


def _state_nbytes(state: dict[str, Any]) -> int:
    n = 0
    stack: list[Any] = [state]
    while stack:
        x = stack.pop()
        if isinstance(x, torch.Tensor):
            n += x.numel() * x.element_size()
        elif isinstance(x, dict):
            stack.extend(x.values())
    return n


class RayBackend:
    """Evaluate each generation of a driver :class:`OpenAIES` on Ray actors.

    Args:
        es: the driver's ES (source of truth: its state is checkpointed and updated by the caller).
        task_factory: picklable zero-argument callable building one task per actor.
        num_actors: number of actors (each evaluates a contiguous slice of pairs).
        address: ``ray.init`` address for an existing cluster; None starts a local one.
        num_cpus_per_actor: CPUs reserved per actor (also its torch thread count).
        max_restarts: Ray restarts per actor (-1 = unlimited).
        max_attempts: evaluations of one slice before the generation fails.
        retry_timeout_s: how long to wait for a restarting actor before replacing it.
        fault: test hook (:class:`FaultInjection`).
        init_kwargs: extra ``ray.init`` arguments (e.g. ``runtime_env``).

    Use: ``res = backend.evaluate(es); stats = es.update(res.fitness, res.obs_sums)``.
    """

    def __init__(
        self,
        es: OpenAIES,
        task_factory: Callable[[], EpisodicTask],
        num_actors: int = 2,
        address: str | None = None,
        num_cpus_per_actor: int = 1,
        max_restarts: int = -1,
        max_attempts: int = 4,
        retry_timeout_s: float = 120.0,
        fault: FaultInjection | None = None,
        init_kwargs: dict[str, Any] | None = None,
    ) -> None:
        import ray

        if num_actors < 1:
            raise ValueError("num_actors must be >= 1")
        self._ray = ray
        self._owns_ray = False
        if not ray.is_initialized():
            kw = dict(init_kwargs or {})
            if address is not None:
                ray.init(address=address, **kw)
            else:
                kw.setdefault("num_cpus", num_actors * num_cpus_per_actor)
                kw.setdefault("include_dashboard", False)
                kw.setdefault("log_to_driver", True)
                ray.init(**kw)
            self._owns_ray = True
        self.num_actors = min(int(num_actors), es.n_pairs)
        self.num_cpus_per_actor = int(num_cpus_per_actor)
        self.max_restarts = int(max_restarts)
        self.max_attempts = int(max_attempts)
        self.retry_timeout_s = float(retry_timeout_s)
        self.task_factory = task_factory
        self.fault = fault
        self.policy_config = es.policy.config()
        self.es_config = asdict(es.config)
        self.stats = RayStats()
        self._remote_cls = ray.remote(ESWorker)
        self.actors = [self._new_actor(i) for i in range(self.num_actors)]
        bounds = np.linspace(0, es.n_pairs, self.num_actors + 1).round().astype(int)
        self.slices = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]

    def _new_actor(self, i: int):
        return self._remote_cls.options(
            num_cpus=self.num_cpus_per_actor, max_restarts=self.max_restarts, max_task_retries=0
        ).remote(i, self.policy_config, self.es_config, self.task_factory, self.num_cpus_per_actor, self.fault)

    def actor_pids(self) -> list[int]:
        return self._ray.get([a.pid.remote() for a in self.actors])

    # ------------------------------------------------------------------ one generation
    def evaluate(self, es: OpenAIES) -> PopulationResult:
        """Evaluate the driver's current generation on the actors; all members, in order."""
        ray = self._ray
        g, fp = es.generation, es.fingerprint()
        last, last_sums = es.last_fitness, es.last_obs_sums
        state_ref = None

        def submit(i: int, with_last: bool = True):
            lo, hi = self.slices[i]
            return self.actors[i].run.remote(g, fp, lo, hi, *((last, last_sums) if with_last else (None, None)))

        pending = {submit(i): (i, 1, time.monotonic()) for i in range(self.num_actors)}
        results: dict[int, PopulationResult] = {}
        syncs = [0] * self.num_actors
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            ref = ready[0]
            i, attempt, t0 = pending.pop(ref)
            try:
                out = ray.get(ref)
            except ray.exceptions.RayActorError as e:
                self.stats.actor_failures += 1
                self.stats.events.append(
                    f"gen {g}: actor {i} failed ({type(e).__name__}); re-evaluating pairs {self.slices[i]}"
                )
                if attempt >= self.max_attempts:
                    raise RuntimeError(f"ES generation {g}: slice {self.slices[i]} failed {attempt} times") from e
                self.stats.reevaluated_slices += 1
                pending[self._retry(i, g, fp, t0)] = (i, attempt + 1, t0)
                continue
            if out["status"] == "sync":
                syncs[i] += 1
                if syncs[i] > self.max_attempts:
                    raise RuntimeError(f"ES generation {g}: actor {i} stays out of sync after {syncs[i] - 1} resyncs")
                if state_ref is None:
                    state = es.state_dict()
                    state_ref = ray.put(state)
                    nbytes = _state_nbytes(state)
                else:
                    nbytes = _state_nbytes(es.state_dict())
                self.stats.resyncs += 1
                self.stats.state_bytes_sent += nbytes
                self.actors[i].set_state.remote(state_ref)  # ordered before the next call on this actor
                pending[submit(i, with_last=False)] = (i, attempt, t0)
                continue
            lo, hi = self.slices[i]
            members = range(2 * lo, min(2 * hi, es.population_size))
            episodes = TensorDict(out["episodes"], batch_size=[len(members) * es.episodes_per_member])
            results[i] = PopulationResult(
                g, members, out["fitness"], episodes, int(out["env_steps"]), out.get("obs_sums")
            )
        self.stats.generations += 1
        return PopulationResult.concat(list(results.values()))

    def _retry(self, i: int, g: int, fp: str, t0: float):
        """Resubmit slice ``i`` after a failure: wait for the restart, else replace the actor."""
        ray = self._ray
        lo, hi = self.slices[i]
        deadline = time.monotonic() + self.retry_timeout_s
        while time.monotonic() < deadline:
            try:
                ray.get(self.actors[i].pid.remote(), timeout=max(1.0, deadline - time.monotonic()))
                break  # restarted and alive (its replica is empty: the run below asks for a sync)
            except ray.exceptions.GetTimeoutError:
                break
            except ray.exceptions.ActorDiedError:
                self.stats.replaced_actors += 1
                self.stats.events.append(f"gen {g}: actor {i} cannot be restarted; replacing it")
                self.actors[i] = self._new_actor(i)
                break
            except ray.exceptions.RayActorError:
                time.sleep(0.5)  # still restarting
        return self.actors[i].run.remote(g, fp, lo, hi, None)

    def shutdown(self) -> None:
        """Kill the actors (and the local Ray cluster if this backend started it)."""
        for a in self.actors:
            try:
                self._ray.kill(a, no_restart=True)
            except Exception:
                pass
        self.actors = []
        if self._owns_ray:
            self._ray.shutdown()
            self._owns_ray = False
