"""The MPC-ROM / MPC-LIN / MPC-ROM-OF controller (PROBLEM.md §5): receding horizon, warm starts, fallbacks.

See :mod:`torchrl_bldg.control.mpc` for the problem it solves; the Pyomo model lives in
:mod:`.mpc_model`, the solvers in :mod:`.mpc_solver`, the forecast modes and their checks in
:mod:`.forecast`, the offset-free MPC's disturbance estimate in :mod:`.disturbance`. The
numpy ROM step and stage cost it uses for warm starts and the plan safeguard are the
project's single implementations (:class:`~torchrl_bldg.building.rom.RomNumpy`,
:func:`~torchrl_bldg.building.costs.stage_costs_np`).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import pyomo.environ as pyo

from ..building import constants as C
from ..building.costs import hvac_power_np, stage_costs_np
from ..building.rom import ARXParams, RomNumpy
from ..building.rom_lagged import IntervalHistory, LaggedRom, Stepper
from ..data.dataset import ExogenousSeries
from ..data.dr import EpisodeSpec
from .disturbance import DEFAULT_GAIN, DisturbanceEstimator
from .forecast import EpisodeArrays, Forecaster, check_zone_temperatures
from .mpc_model import TAIL_P_BAR, TAIL_T_HIGH, TAIL_T_LOW, ModelHandles, ProblemData, build_mpc_model
from .mpc_solver import PyomoSolver, describe_solver
from .rule_based import RuleBasedController

logger = logging.getLogger(__name__)

_ACTION_LOW = np.asarray(C.ACTION_LOW, dtype=np.float64)
_ACTION_HIGH = np.asarray(C.ACTION_HIGH, dtype=np.float64)
#: solver descriptions already logged in this process (the solver in use is logged once)
_LOGGED_SOLVERS: set[str] = set()


@dataclass
class FallbackEvent:
    """One fallback: step of day, day, why, and which action was used instead."""

    month: int
    day: int
    step: int
    reason: str
    source: str  # "shifted_plan" | "rule_based"


class MPCController:
    """MPC-ROM / MPC-LIN / MPC-ROM-OF controller with the DESIGN.md controller interface.

    ``controller.reset(spec)`` at the start of an episode, then ``controller(obs) -> (6,)``
    physical action ``[ṁ1..ṁ5 kg/s, T_da °C]`` each step. Needs ``obs["step_of_day"]``,
    ``obs["T"]`` (5,) [°C] and, when ``reset`` got no spec, ``obs["month"]``/``obs["day"]``
    (the day is then assumed to have no DR event).

    Args:
        params: the ROM; the model the MPC plans with, of any order. With a higher order
            (``L = max(n_a, n_b) > 1`` lags) every variant plans after the last ``L - 1``
            intervals it saw (their measured start temperatures, its own actions, the actual
            exogenous inputs, :mod:`~torchrl_bldg.building.rom_lagged`); at its first step, or
            after a step it did not see, it assumes those intervals were like the current one
            (the measured temperatures, the fallback's action, the last interval's exogenous
            inputs).
        exogenous: exogenous series: the day as it happens (rows ``r0..r0+287``), the source
            of every forecast mode.
        horizon: look-ahead in steps (default 48 = the DR notice); ``None`` = shrinking
            horizon to the end of the day (oracle bound). Always truncated at step 288.
        linearized: MPC-LIN (dynamics linearized around the previous plan) instead of MPC-ROM.
        solver: ``"auto"`` (default: real IPOPT via ``"cyipopt"`` when installed, else
            ``"ripopt"``), ``"cyipopt"``, ``"ripopt"`` or ``"ipopt"`` (executable).
        solver_options: overrides of :data:`~.mpc_solver.DEFAULT_SOLVER_OPTIONS`.
        interface: ``"persistent"`` (default) or ``"factory"``, see :mod:`.mpc_solver`.
        time_limit: wall-time limit per solve [s] (a solve over it counts as failed);
            ``"auto"`` = ``5 + 0.05·n`` s for an ``n``-step model, ``None`` = no limit.
        fallback: controller used when no previous plan is available (default
            :class:`RuleBasedController`); also completes warm-start candidates.
        safeguard: keep a new plan only if it is not worse on the exact ROM than the shifted
            previous plan (default: on for MPC-ROM, off for MPC-LIN).
        resolve_every: re-solve every this many steps and follow the plan in between
            (default 1 = classical receding horizon).
        occupied_hours: comfort schedule (must match the env's).
        max_backoff: after ``j`` consecutive failed solves the next solve is attempted
            ``min(2^(j-1), max_backoff)`` steps later (fallback actions in between, counted),
            so a solver that keeps failing cannot stall an evaluation.
        offset_free: offset-free MPC (MPC-ROM-OF with ``linearized=False``): a per-zone
            disturbance estimate added to every predicted step (:mod:`.disturbance`).
        disturbance_gain: its filter gain ``L`` in (0, 1] (default 0.5; ``offset_free`` only).
        forecast: ``"perfect"`` (default), ``"persistence"`` or ``"noisy"`` (:mod:`.forecast`).
        forecast_noise: the ``noisy`` mode's error size (:class:`~.forecast.ForecastNoise` or a
            dict of its fields; default σ_T = 1 K, σ_Q = 20 %, AR 0.95 per step).
        forecast_seed: the ``noisy`` mode's seed (with the day: the same error for every
            controller on a given day).

    Raises (at ``reset``): :class:`~.forecast.ForecastError` when the day's forecast or
    initial state is non-finite or implausible — one error naming the series and steps.

    Attributes:
        solver_name: the solver in use (``"cyipopt"``, ``"ripopt"``, ``"ipopt"``).
        fallback_count: number of steps whose action came from a fallback.
        fallback_log: list of :class:`FallbackEvent`.
        solve_times: wall time [s] of every decision (problem update + solve + checks).
        n_solves: number of solver calls; plan_rejections: safeguard rejections.
        last_plan: ``(n, 6)`` most recent plan; last_predicted_cost: its predicted cost
            (exact-ROM cost for MPC-ROM, the NLP objective for MPC-LIN).
        last_solution: the latest successful solve's arrays over its ``n`` active steps
            (``m_dot``, ``T_da``, ``T`` = predicted states at the end of each step, ``v``,
            ``u``, ``e``, ``P``).
        prediction_log: ``(step, predicted cost)`` of every accepted plan this episode.
        ep: the day's arrays the plans use (the forecast); ep_actual: the day as it happens
            (the same object with the perfect forecast).
        forecaster: the :class:`~.forecast.Forecaster` in use.
        disturbance: the :class:`~.disturbance.DisturbanceEstimator` (``offset_free``), else None.
    """

    def __init__(
        self,
        params: ARXParams,
        exogenous: ExogenousSeries,
        horizon: int | None = 48,
        linearized: bool = False,
        solver: str = "auto",
        solver_options: dict[str, Any] | None = None,
        interface: str | None = None,
        time_limit: float | str | None = "auto",
        fallback: Callable[[dict], np.ndarray] | None = None,
        safeguard: bool | None = None,
        resolve_every: int = 1,
        occupied_hours: tuple[float, float] = C.OCCUPIED_HOURS,
        max_backoff: int = 12,
        offset_free: bool = False,
        disturbance_gain: float = DEFAULT_GAIN,
        forecast: str = "perfect",
        forecast_noise: Any = None,
        forecast_seed: int = 0,
    ) -> None:
        if horizon is not None and not (1 <= int(horizon) <= C.STEPS_PER_DAY):
            raise ValueError(f"horizon must be in 1..{C.STEPS_PER_DAY} or None, got {horizon}")
        if resolve_every < 1:
            raise ValueError("resolve_every must be >= 1")
        self.lags = max(params.n_a, params.n_b)
        self.params = params
        self.exogenous = exogenous
        self.horizon = None if horizon is None else int(horizon)
        self.linearized = bool(linearized)
        self.n_model = C.STEPS_PER_DAY if self.horizon is None else self.horizon
        if time_limit == "auto":
            time_limit = 5.0 + 0.05 * self.n_model
        elif isinstance(time_limit, str):
            raise ValueError(f"time_limit must be seconds, None or 'auto', got {time_limit!r}")
        self.solver = PyomoSolver(
            solver, solver_options, interface=interface, time_limit=time_limit, linearized=self.linearized
        )
        desc = self.solver.describe()
        if desc not in _LOGGED_SOLVERS:
            _LOGGED_SOLVERS.add(desc)
            (logger.info if self.solver.name == "cyipopt" else logger.warning)("MPC solver: %s", desc)
        self.fallback = fallback if fallback is not None else RuleBasedController(occupied_hours=occupied_hours)
        self.safeguard = (not self.linearized) if safeguard is None else bool(safeguard)
        self.resolve_every = int(resolve_every)
        self.occupied_hours = occupied_hours
        self.rom = RomNumpy(params) if self.lags == 1 else LaggedRom(params)
        self.forecaster = Forecaster(forecast, forecast_noise, forecast_seed)
        self.offset_free = bool(offset_free)
        self.disturbance = DisturbanceEstimator(params, disturbance_gain) if self.offset_free else None
        self.model: pyo.ConcreteModel | None = None
        self._h: ModelHandles | None = None
        self.max_backoff = int(max_backoff)
        self.reset_stats()
        self.last_predicted_cost: float = float("nan")
        self.reset(None)

    # ------------------------------------------------------------------ public API
    @property
    def name(self) -> str:
        h = "shrink" if self.horizon is None else f"H{self.horizon}"
        of = "-OF" if self.offset_free else ""
        fc = "" if self.forecaster.perfect else f"-{self.forecaster.mode}"
        return f"MPC-{'LIN' if self.linearized else 'ROM'}{of}-{h}{fc}"

    @property
    def solver_name(self) -> str:
        """The NLP solver in use (``"auto"`` resolved)."""
        return self.solver.name

    def reset(self, spec: EpisodeSpec | None = None) -> None:
        """Start an episode: load and check the day's forecasts (``spec``), build the model once.

        With ``spec=None`` the day is taken from the first observation (no DR event).
        The disturbance estimate (``offset_free``) restarts at zero. Counters
        (``fallback_count``, ``solve_times``, the disturbance statistics…) accumulate across
        episodes; use :meth:`reset_stats` to clear them.
        """
        self._plan, self._plan_t0 = None, -1
        self._last_solve_t = -1
        self._warm_iter: tuple[int, np.ndarray] | None = None
        self._sol_plan: tuple[int, np.ndarray] | None = None  # the latest solve's own plan
        self._fail_streak, self._next_try_t = 0, -1
        self.solver.reset_warm_start()
        self.last_plan: np.ndarray | None = None
        self.last_solution: dict[str, np.ndarray] | None = None
        self.prediction_log: list[tuple[int, float]] = []
        self.spec: EpisodeSpec | None = None
        self.ep: EpisodeArrays | None = None
        self.ep_actual: EpisodeArrays | None = None
        self._pred_rom = self.rom  # the model of the predictions (ROM + d when offset-free)
        self._step_ctx: tuple[int, np.ndarray] | None = None  # (t, T) of the decision being made
        # higher-order ROM: the intervals before the decision being made, and the step of the last one
        self._past: IntervalHistory | None = None
        self._past_t = -2
        self._past_now: IntervalHistory | None = None
        if self.disturbance is not None:
            self.disturbance.reset()
        if spec is not None:
            self._start_episode(spec)

    def reset_stats(self) -> None:
        self.fallback_count, self.fallback_log, self.solve_times = 0, [], []
        self.n_solves, self.plan_rejections = 0, 0
        self.solve_infos: list = []
        if self.disturbance is not None:
            self.disturbance.reset_stats()

    def __call__(self, obs: dict) -> np.ndarray:
        t0 = time.perf_counter()
        try:
            self._step_ctx = None
            action = self._act(obs)
            if self.disturbance is not None:  # the applied action, for the next step's error
                if self._step_ctx is None:
                    self.disturbance.forget()
                else:
                    self.disturbance.record(*self._step_ctx, action, self._past_now if self.lags > 1 else None)
            if self.lags > 1:
                self._remember(action)
            return action
        finally:
            self.solve_times.append(time.perf_counter() - t0)

    def stats(self) -> dict[str, Any]:
        """Solve-time and fallback summary (times in seconds; ``phase_s``: totals of the
        solver's setup / solve / load phases over the successful solves; ``starts``: how the
        successful solves started, :class:`~.mpc_solver.SolveInfo` ``start``, and
        ``iteration_cap``: the fallbacks after IPOPT's iteration limit); ``forecast``; with
        ``offset_free`` the disturbance statistics (:meth:`~.disturbance.DisturbanceEstimator.stats`:
        mean ``|d|`` per zone, the one-step prediction errors without and with it)."""
        st = np.asarray(self.solve_times) if self.solve_times else np.zeros(1)
        infos = self.solve_infos
        out = {
            "controller": self.name,
            "solver": self.solver.name,
            "interface": self.solver.interface,
            "decisions": len(self.solve_times),
            "solves": self.n_solves,
            "fallbacks": self.fallback_count,
            "plan_rejections": self.plan_rejections,
            "time_median_s": float(np.median(st)),
            "time_p95_s": float(np.percentile(st, 95)),
            "time_total_s": float(st.sum()),
            "iterations": int(sum(max(i.iterations, 0) for i in infos)),
            "phase_s": {
                "setup": float(sum(i.setup_time for i in infos)),
                "solve": float(sum(i.solve_time for i in infos)),
                "load": float(sum(i.load_time for i in infos)),
            },
            "starts": {k: sum(i.start == k for i in infos) for k in ("warm", "cold", "robust", "retry")},
            "iteration_cap": sum("Maximum number of iterations" in e.reason for e in self.fallback_log),
            "forecast": self.forecaster.mode,
        }
        if self.disturbance is not None:
            out |= self.disturbance.stats()
        return out

    def describe_solver(self) -> str:
        return describe_solver(self.solver.name)

    def load_solution(self) -> None:
        """Write :attr:`last_solution` into the Pyomo model's variables (inspection only;
        the persistent IPOPT path never touches Pyomo components while solving)."""
        if self._h is None or self.last_solution is None:
            return
        for name, val in self.last_solution.items():
            for var, x in zip(self._h.flat(name), np.asarray(val).reshape(-1).tolist()):
                var.set_value(x, skip_validation=True)

    # ------------------------------------------------------------------ internals
    def _start_episode(self, spec: EpisodeSpec) -> None:
        # KeyError: unknown day (or no previous day for persistence); ForecastError: bad
        # forecast (one message, before any solve)
        actual = EpisodeArrays.from_spec(self.exogenous, spec, self.occupied_hours)
        ep = self.forecaster.apply(actual, self.exogenous, spec)  # `actual` itself when perfect
        self.spec, self.ep, self.ep_actual = spec, ep, actual
        if self.model is None:
            self.model = build_mpc_model(self.params, self.n_model, self.linearized, disturbance=self.offset_free)
            self._h = ModelHandles(self.model)
            self.solver.bind(self._h)

    def _obs_context(self, obs: dict) -> tuple[int, np.ndarray]:
        """Validate the observation (raises ValueError) and switch to its day if needed
        (raises KeyError when the exogenous series has no forecast for that day)."""
        t = int(obs["step_of_day"])
        if not (0 <= t < C.STEPS_PER_DAY):
            raise ValueError(f"step_of_day {t} outside 0..{C.STEPS_PER_DAY - 1}")
        T = check_zone_temperatures(obs["T"], self.params.n_zones)
        if self.spec is None or (
            "month" in obs and (int(obs["month"]), int(obs["day"])) != (self.spec.month, self.spec.day)
        ):
            if "month" not in obs:
                raise ValueError("MPCController needs reset(spec) or obs['month'/'day']")
            self.reset(EpisodeSpec(int(obs["month"]), int(obs["day"]), None))
        return t, T

    def _fallback_obs(self, t: int, T: np.ndarray) -> dict:
        ep = self.ep_actual  # calendar and the last completed interval's (measured) T_out
        assert ep is not None
        return {
            "step_of_day": t,
            "hour": float(ep.hour[t]),
            "weekday": bool(ep.weekday[t]),
            "month": self.spec.month if self.spec else 0,
            "day": self.spec.day if self.spec else 0,
            "T": T,
            "T_out": float(ep.T_out[t - 1]) if t > 0 else float("nan"),
        }

    def _rule_action(self, t: int, T: np.ndarray) -> np.ndarray:
        a = np.asarray(self.fallback(self._fallback_obs(t, T)), dtype=np.float64)
        return np.clip(a, _ACTION_LOW, _ACTION_HIGH)

    def _candidate(
        self, t: int, T: np.ndarray, n: int, source: tuple[int, np.ndarray] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Actions ``(n, 6)`` and their ROM states ``(n+1, 5)`` from state ``T`` at step t: the
        shifted plan ``source = (t0, plan)`` (default: the previous accepted plan), completed
        by the fallback (rule-based) controller in closed loop on the ROM."""
        ep = self.ep
        assert ep is not None
        if source is None and self._plan is not None:
            source = (self._plan_t0, self._plan)
        acts = np.empty((n, 6))
        states = np.empty((n + 1, T.shape[0]))
        states[0] = T
        n_prev = 0
        if source is not None:
            t0, plan = source
            off = t - t0
            if 0 <= off < len(plan):
                n_prev = min(n, len(plan) - off)
                acts[:n_prev] = plan[off : off + n_prev]
        stepper = Stepper(self._pred_rom, T, self._past_now) if self.lags > 1 else None
        for k in range(n):
            tk = t + k
            if k >= n_prev:
                # past the shifted plan: hold its last action (the plan's own tail choice);
                # the rule-based controller only when there is no plan. Completing a plan
                # with rule-based actions (full flow, P ≈ 130–160 kW > P̄) made a warm start
                # 100× costlier than the optimum and doubled IPOPT's iterations.
                acts[k] = acts[n_prev - 1] if n_prev > 0 else self._rule_action(tk, states[k])
            if stepper is not None:
                states[k + 1] = stepper.advance(acts[k], ep.T_out[tk], ep.Q_solar[tk], ep.Q_int[tk])
            else:
                states[k + 1] = self._pred_rom.step(
                    states[k], acts[k, :5], acts[k, 5], ep.T_out[tk], ep.Q_solar[tk], ep.Q_int[tk]
                )
        return acts, states

    def _iterate_plan(self, n: int) -> np.ndarray | None:
        """Actions ``(n, 6)`` of the failed solve's last iterate (warm start only), or None."""
        it = self.solver.last_iterate
        if it is None:
            return None
        plan = np.concatenate([it["m_dot"][:n], it["T_da"][:n, None]], axis=1)
        if not np.all(np.isfinite(plan)):
            return None
        return np.clip(plan, _ACTION_LOW, _ACTION_HIGH)

    def plan_cost(self, t: int, T: np.ndarray, actions: np.ndarray) -> float:
        """Exact-ROM cost of applying ``actions (n, 6)`` from state ``T`` at step ``t`` (steps
        t..t+n-1) under the forecast (offset-free: the ROM plus the disturbance estimate; a
        higher-order ROM: after the intervals before the latest decision, i.e. call it for the
        step just decided)."""
        ep = self.ep
        assert ep is not None
        sl = slice(t, t + actions.shape[0])
        return self._states_cost(
            t, actions, self._rollout(T, actions, ep.T_out[sl], ep.Q_solar[sl], ep.Q_int[sl], self._past_now)
        )

    def _states_cost(self, t: int, actions: np.ndarray, states: np.ndarray) -> float:
        """Cost under the forecast of ``actions (n, 6)`` from step ``t`` given their predicted
        ``states (n+1, 5)`` (a :meth:`_candidate` or :meth:`plan_cost` rollout)."""
        ep = self.ep
        assert ep is not None
        sl = slice(t, t + actions.shape[0])
        return float(
            stage_costs_np(
                states[1:], actions, ep.T_out[sl], ep.T_low[sl], ep.T_high[sl], ep.weights[sl], ep.P_bar[sl]
            ).sum()
        )

    def _problem_data(self, t: int, T: np.ndarray, n: int, acts: np.ndarray, states: np.ndarray) -> ProblemData:
        """The numbers of the solve at step ``t``: forecasts, weights and band of steps
        t..t+n-1, the measured state, the warm start ``acts (n, 6)`` / ``states (n+1, 5)``
        (and MPC-LIN's expansion point: the same trajectory; the offset-free MPC's disturbance
        estimate); steps ``n..N-1`` frozen."""
        ep = self.ep
        assert ep is not None
        N = self.n_model
        sl = slice(t, t + n)

        def pad(x: np.ndarray) -> np.ndarray:  # (n, ...) -> (N, ...), the tail repeats the last step
            return x if n == N else np.concatenate([x, np.repeat(x[-1:], N - n, axis=0)])

        T_out, Qs, Qi = pad(ep.T_out[sl]), pad(ep.Q_solar[sl]), pad(ep.Q_int[sl])
        acts_f = pad(acts)
        states_f = states
        if n < N:  # tail states: the ROM under the frozen actions (a higher order: after the plan's own intervals)
            past = self._past_now.then(states[:-1], acts, T_out[:n], Qs[:n], Qi[:n]) if self.lags > 1 else None
            states_f = np.concatenate(
                [states, self._rollout(states[-1], acts_f[n:], T_out[n:], Qs[n:], Qi[n:], past)[1:]]
            )
        T_low, T_high, w, P_bar = (
            pad(ep.T_low[sl]).copy(),
            pad(ep.T_high[sl]).copy(),
            pad(ep.weights[sl]).copy(),
            pad(ep.P_bar[sl]).copy(),
        )
        T_low[n:], T_high[n:], w[n:], P_bar[n:] = TAIL_T_LOW, TAIL_T_HIGH, 0.0, TAIL_P_BAR
        Tn = states_f[1:]
        dev = np.maximum(Tn - T_high[:, None], 0.0) + np.maximum(T_low[:, None] - Tn, 0.0)
        P = hvac_power_np(acts_f[:, :5], acts_f[:, 5], T_out)
        extra = dict(m_bar=acts_f[:, :5], T_da_bar=acts_f[:, 5], T_bar=states_f[:-1]) if self.linearized else {}
        if self.disturbance is not None:
            extra["d"] = self.disturbance.d.copy()
        if self.lags > 1:
            extra["hist"] = self.rom.history_terms(self._past_now)[: self._h.n_hist if self._h else None]
        return ProblemData(
            n=n, T0=T, T_out=T_out, Q_solar=Qs, Q_int=Qi, T_low=T_low, T_high=T_high, w=w, P_bar=P_bar,
            m_dot=acts_f[:, :5], T_da=acts_f[:, 5], T=Tn, v=np.minimum(dev, 1.0), u=np.maximum(dev - 1.0, 0.0),
            e=np.maximum(P - P_bar, 0.0), P=P, **extra,
        )  # fmt: skip

    def _act(self, obs: dict) -> np.ndarray:
        if obs.get("warmup", False):  # EnergyPlus warm-up days: not evaluated, no planning
            return np.clip(np.asarray(self.fallback(obs), dtype=np.float64), _ACTION_LOW, _ACTION_HIGH)
        try:
            t, T = self._obs_context(obs)
        except KeyError as exc:  # a day without forecasts (e.g. outside the dataset)
            self.spec, self.ep, self.ep_actual = None, None, None
            return self._do_fallback(
                int(obs["step_of_day"]), np.asarray(obs["T"], dtype=np.float64), f"KeyError: {exc}", obs
            )
        self._step_ctx = (t, T)
        if self.disturbance is not None:
            self._estimate(t, T)
        if self.lags > 1:
            self._past_now = self._history(t, T)
        # follow the current plan between re-solves
        if self.resolve_every > 1 and self._plan is not None:
            off = t - self._plan_t0
            if 0 < off < min(self.resolve_every, len(self._plan)):
                return self._plan[off].copy()
        if t < self._next_try_t:  # back off after consecutive failed solves
            return self._do_fallback(t, T, f"waiting after {self._fail_streak} failed solve(s)")
        n = min(self.n_model, C.STEPS_PER_DAY - t)
        try:
            base, base_states = self._candidate(t, T, n)  # shifted plan (else rule-based rollout)
            acts, states = base, base_states
            if self._warm_iter is not None and self._warm_iter[0] > self._plan_t0:
                acts, states = self._candidate(t, T, n, self._warm_iter)  # continue a failed solve
            elif self._sol_plan is not None and self._sol_plan[1] is not self._plan:
                # the safeguard kept another plan: the primal warm start is still the solver's
                # own previous solution, which the shifted multipliers belong to (a mixed
                # primal-dual start cost up to ~100 iterations)
                acts, states = self._candidate(t, T, n, self._sol_plan)
            data = self._problem_data(t, T, n, acts, states)
            self.n_solves += 1
            d = t - self._last_solve_t if self._last_solve_t >= 0 else 0
            sol = self.solver.solve(data, shift=d)
            self.solve_infos.append(self.solver.last_info)
            self._last_solve_t = t
            plan = np.concatenate([sol["m_dot"][:n], sol["T_da"][:n, None]], axis=1)
            if not np.all(np.isfinite(plan)):
                raise RuntimeError("solution contains NaN/inf")
            plan = np.clip(plan, _ACTION_LOW, _ACTION_HIGH)
            self._sol_plan = (t, plan)
        except Exception as exc:  # a failed solve must never crash an evaluation
            warm = self._iterate_plan(n)
            self._warm_iter = None if warm is None else (t, warm)
            self._fail_streak += 1
            self._next_try_t = t + min(2 ** (self._fail_streak - 1), self.max_backoff)
            return self._do_fallback(t, T, f"{type(exc).__name__}: {exc}")
        self.last_solution = {k: v[:n] for k, v in sol.items()}
        self._warm_iter = None
        self._fail_streak, self._next_try_t = 0, -1
        predicted = self.solver.last_info.objective
        if self.safeguard:
            predicted = self.plan_cost(t, T, plan)
            # the candidates' costs from their own rollouts (the same model, state and history)
            alternatives = [(base, base_states)] if acts is base else [(base, base_states), (acts, states)]
            for alt, alt_states in alternatives:
                alt_cost = self._states_cost(t, alt, alt_states)
                if alt_cost < predicted - 1e-9 * max(1.0, abs(alt_cost)):
                    plan, predicted = alt, alt_cost
                    self.plan_rejections += 1
        self._plan, self._plan_t0 = plan, t
        self.last_plan, self.last_predicted_cost = plan, predicted
        self.prediction_log.append((t, predicted))
        return plan[0].copy()

    def _rollout(
        self, T: np.ndarray, actions: np.ndarray, T_out, Q_solar, Q_int, past: IntervalHistory | None
    ) -> np.ndarray:
        """States ``(n+1, 5)`` of the prediction model from ``T`` (a higher-order ROM: after the
        intervals ``past``; a first-order one ignores it)."""
        if self.lags > 1:
            return self._pred_rom.rollout(T, actions, T_out, Q_solar, Q_int, past)
        return self._pred_rom.rollout(T, actions, T_out, Q_solar, Q_int)

    def _history(self, t: int, T: np.ndarray) -> IntervalHistory:
        """The ``L - 1`` intervals before step ``t``: those this controller saw, or (first step,
        or a step it did not see) the steady assumption of the class docstring."""
        if self._past is not None and self._past_t == t - 1:
            return self._past
        ea = self.ep_actual
        assert ea is not None
        k = max(t - 1, 0)
        return IntervalHistory.steady(
            self.lags - 1, T, self._rule_action(t, T), ea.T_out[k], ea.Q_solar[k], ea.Q_int[k]
        )

    def _remember(self, action: np.ndarray) -> None:
        """Append the interval just decided (its start temperatures, the action, the actual
        exogenous inputs) to the history; a step without a context (no day) clears it."""
        ctx, ea = self._step_ctx, self.ep_actual
        if ctx is None or ea is None or self._past_now is None:
            self._past, self._past_t = None, -2
            return
        t, T = ctx
        self._past = self._past_now.then(T, action, ea.T_out[t], ea.Q_solar[t], ea.Q_int[t])
        self._past_t = t

    def _estimate(self, t: int, T: np.ndarray) -> None:
        """Offset-free MPC: filter in the one-step prediction error of the previous step (its
        actual exogenous inputs, :mod:`.disturbance`); the predictions then use ROM + d."""
        dist, ea = self.disturbance, self.ep_actual
        if dist is None or ea is None or not dist.expects(t):
            return
        k = t - 1
        dist.update(T, ea.T_out[k], ea.Q_solar[k], ea.Q_int[k])
        self._pred_rom = dist.prediction_rom()

    def _do_fallback(self, t: int, T: np.ndarray, reason: str, obs: dict | None = None) -> np.ndarray:
        self.fallback_count += 1
        src = "rule_based"
        action = None
        if self._plan is not None and self.spec is not None:
            off = t - self._plan_t0
            if 0 <= off < len(self._plan):
                action, src = self._plan[off].copy(), "shifted_plan"
        if action is None:
            if obs is not None:
                action = np.clip(np.asarray(self.fallback(obs), dtype=np.float64), _ACTION_LOW, _ACTION_HIGH)
            else:
                action = self._rule_action(t, T)
        month = int(obs["month"]) if obs is not None and "month" in obs else (self.spec.month if self.spec else 0)
        day = int(obs["day"]) if obs is not None and "day" in obs else (self.spec.day if self.spec else 0)
        ev = FallbackEvent(month, day, t, reason, src)
        self.fallback_log.append(ev)
        logger.warning(
            "%s fallback #%d at %02d-%02d step %d (%s) -> %s",
            self.name,
            self.fallback_count,
            ev.month,
            ev.day,
            t,
            reason,
            src,
        )
        return action
