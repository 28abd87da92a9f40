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
"""

from __future__ import annotations

import os
from collections.abc import Sequence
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
            with ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker, initargs=(factory, env_kwargs)) as pool:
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
