"""Multi-process closed-loop evaluation of many cases (days × DR events) with a progress bar.

Each case is an independent ``B = 1`` episode (:func:`.closed_loop.run_episode`), so cases
spread over worker processes with no communication but the case in and the
:class:`~.closed_loop.EpisodeResult` out. Controllers are built *inside* the workers from a
picklable ``factory(env) -> controller`` (e.g. :class:`.closed_loop.MPCFactory`,
:class:`.closed_loop.RuleBasedFactory`), so Pyomo models, solver processes and temp files
never cross process boundaries.

Workers are started with the ``spawn`` method (safe with torch/OpenMP threads), run with
one BLAS/OpenMP/torch thread each (the MPC solvers are single-threaded anyway) and take
cases in the order given. With ``n_workers=1`` everything runs in-process (debugging).

:func:`map_tasks` is the generic form used by :mod:`.protocol`: any picklable
``fn(item)`` over work items (a controller on one case, on the ROM or on EnergyPlus) on a
local process pool or on a Ray cluster (``backend="ray"``), with the same progress bar.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
from typing import Any

from ..data.dr import EpisodeSpec
from .closed_loop import ControllerFactory, EpisodeResult, run_episode

_THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "RAYON_NUM_THREADS")

# per-worker state (set by the initializer)
_WORKER: dict[str, Any] = {}


def default_workers(n_cases: int) -> int:
    """Worker count: one per CPU core available to this process, at most one per case."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        cores = os.cpu_count() or 1
    return max(1, min(cores, n_cases))


def _init_worker(factory: ControllerFactory, env_kwargs: dict[str, Any] | None) -> None:
    for k in _THREAD_ENV:
        os.environ[k] = "1"
    import torch

    torch.set_num_threads(1)
    _WORKER["factory"] = factory
    _WORKER["env_kwargs"] = env_kwargs


def _run_case(index: int, spec: EpisodeSpec) -> tuple[int, EpisodeResult]:
    from .closed_loop import _make_env

    env = _make_env([spec], _WORKER["env_kwargs"])
    ctl = _WORKER["factory"](env)
    return index, run_episode(ctl, spec, env=env)


def evaluate_parallel(
    factory: ControllerFactory,
    cases: Sequence[EpisodeSpec],
    n_workers: int | None = None,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = True,
    desc: str | None = None,
) -> list[EpisodeResult]:
    """Run ``factory(env)``'s controller on every case, spread over processes.

    Args:
        factory: picklable ``factory(env) -> controller`` (called once per case, in the
            worker, with that case's ``B = 1`` eval env).
        cases: the episodes to run (e.g. :func:`torchrl_bldg.data.dr.evaluation_cases`).
        n_workers: processes (default: :func:`default_workers`); 1 = in-process.
        env_kwargs: :class:`BuildingEnv` keyword arguments (``dataset``, ``rom``,
            ``dtype``…); must be picklable.
        progress: show a tqdm progress bar (one tick per finished case).
        desc: progress-bar label (default: the factory's class name).
    Returns:
        the results in the order of ``cases``.
    """
    from tqdm.auto import tqdm

    cases = list(cases)
    n_workers = default_workers(len(cases)) if n_workers is None else max(1, int(n_workers))
    desc = desc or type(factory).__name__
    results: list[EpisodeResult | None] = [None] * len(cases)
    bar = tqdm(total=len(cases), desc=desc, unit="day", disable=not progress)
    try:
        if n_workers == 1:
            _init_worker_inprocess(factory, env_kwargs)
            for i, spec in enumerate(cases):
                _, results[i] = _run_case(i, spec)
                bar.update(1)
        else:
            ctx = get_context("spawn")
            with ProcessPoolExecutor(
                n_workers, mp_context=ctx, initializer=_init_worker, initargs=(factory, env_kwargs)
            ) as pool:
                pending = {pool.submit(_run_case, i, s) for i, s in enumerate(cases)}
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        i, res = fut.result()
                        results[i] = res
                        bar.update(1)
                        bar.set_postfix_str(f"{res.spec.label}: cost {res.totals['cost']:.2f}")
    finally:
        bar.close()
    return [r for r in results if r is not None]


def _init_worker_inprocess(factory: ControllerFactory, env_kwargs: dict[str, Any] | None) -> None:
    _WORKER["factory"] = factory
    _WORKER["env_kwargs"] = env_kwargs


# ----------------------------------------------------------------------------- generic work map
def _init_threads() -> None:
    for k in _THREAD_ENV:
        os.environ[k] = "1"
    import torch

    torch.set_num_threads(1)


def _call_indexed(fn: Callable[[Any], Any], index: int, item: Any) -> tuple[int, Any]:
    _init_threads()
    return index, fn(item)


def map_tasks(
    fn: Callable[[Any], Any],
    items: Sequence[Any],
    backend: str = "local",
    n_workers: int | None = None,
    address: str | None = None,
    progress: bool = True,
    desc: str = "evaluation",
    postfix: Callable[[Any], str] | None = None,
) -> list[Any]:
    """``[fn(item) for item in items]`` spread over processes, with a tqdm bar.

    Args:
        fn: picklable top-level function (runs in a worker with one BLAS/torch thread).
        items: picklable work items (e.g. one controller on one case).
        backend: ``"local"`` — a ``spawn`` process pool of ``n_workers`` (1 = in-process);
            ``"ray"`` — one Ray task (1 CPU) per item on the cluster at ``address``
            (``"auto"``, ``"ray://…"``), or on a local cluster of ``n_workers`` CPUs started
            here when Ray is not initialized yet (an already initialized Ray is reused).
        n_workers: processes / local Ray CPUs (default: :func:`default_workers`).
        progress: show the bar (one tick per finished item).
        desc: bar label; postfix: ``result -> str`` shown after each finished item.
    Returns:
        results in the order of ``items``.
    """
    from tqdm.auto import tqdm

    items = list(items)
    if not items:
        return []
    n_workers = default_workers(len(items)) if n_workers is None else max(1, int(n_workers))
    out: list[Any] = [None] * len(items)
    done_flags = [False] * len(items)
    bar = tqdm(total=len(items), desc=desc, unit="case", disable=not progress)

    def finish(i: int, res: Any) -> None:
        out[i], done_flags[i] = res, True
        bar.update(1)
        if postfix is not None:
            bar.set_postfix_str(postfix(res))

    try:
        if backend == "ray":
            import ray

            if not ray.is_initialized():
                if address is not None:
                    ray.init(address=address, include_dashboard=False, log_to_driver=False)
                else:
                    ray.init(num_cpus=n_workers, include_dashboard=False, log_to_driver=False)
            remote = ray.remote(num_cpus=1, max_retries=1)(_call_indexed)
            pending = [remote.remote(fn, i, it) for i, it in enumerate(items)]
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    i, res = ray.get(ref)
                    finish(i, res)
        elif backend == "local":
            if n_workers == 1:
                for i, it in enumerate(items):
                    finish(i, fn(it))
            else:
                ctx = get_context("spawn")
                with ProcessPoolExecutor(min(n_workers, len(items)), mp_context=ctx, initializer=_init_threads) as pool:
                    futs = {pool.submit(_call_indexed, fn, i, it) for i, it in enumerate(items)}
                    while futs:
                        done, futs = wait(futs, return_when=FIRST_COMPLETED)
                        for f in done:
                            i, res = f.result()
                            finish(i, res)
        else:
            raise ValueError(f"unknown backend {backend!r} (use 'local' or 'ray')")
    finally:
        bar.close()
    if not all(done_flags):  # pragma: no cover - defensive
        raise RuntimeError("some evaluation tasks did not return")
    return out
