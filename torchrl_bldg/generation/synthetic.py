"""A small synthetic stand-in for the shipped building dataset and ROM.

Used by the tests and the benchmarks when the EnergyPlus-generated assets
(``torchrl_bldg/data/assets/<site>/{dataset.json, excitation.csv.gz, baseline.csv.gz, rom.json}``)
are absent, and by anyone who needs a deterministic, fast-to-build building. It has the
same format as the real dataset (:func:`torchrl_bldg.data.dataset.write_dataset`), the
same run period (June 30 – Aug 10, 5-minute rows) and a hand-made, stable first-order
:class:`~torchrl_bldg.building.rom.ARXParams`:

* ``a = 0.93``, coupling ``0.01`` to each other zone, ``b_out = 0.03`` (the temperature
  weights sum to 1, so with no gains and no cooling a zone settles at ``T_out``);
* ``b_hvac = -0.008`` K per (kg/s·K): full flow at ``T - T_da = 13 K`` cools ≈ 0.23 K/step;
* ``b_solar = 0.06`` K/kW, ``b_int = 0.04`` K/kW, zero offset.

The weather is a daily sinusoid (≈ 23–33 °C) with a per-day random offset, solar gains
are orientation-shaped bells scaled by a per-day clearness, internal gains follow an
office schedule (weekdays 07:00–19:00). The *baseline* trace is the ROM driven by the
rule-based controller; the *excitation* trace is the ROM driven by random held actions.
Everything is drawn from ``numpy.random.default_rng(seed)``: same seed, same files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..building import constants as C
from ..building.rom import N_INPUTS, ARXParams, arx_step_numpy
from ..control.rule_based import RuleBasedController
from ..data.dataset import TRACE_COLUMNS, BuildingDataset, write_dataset

#: (month, day) of the first and last day of the synthetic run period
FIRST_DAY: tuple[int, int] = (6, 30)
N_DAYS: int = 42  # June 30 .. Aug 10
#: day of week (0 = Monday) of June 30 in the synthetic calendar (July 1 is a Monday)
FIRST_DAY_OF_WEEK: int = 6


def synthetic_rom() -> ARXParams:
    """The hand-made, stable first-order ARX model described in the module docstring."""
    nz = C.N_ZONES
    b = np.zeros((nz, 1, N_INPUTS))
    b[:, 0, 0] = 0.03  # T_out
    b[:, 0, 1] = -0.008  # Q_hvac = c_p ṁ (T - T_da)
    b[:, 0, 2] = 0.06  # Q_solar
    b[:, 0, 3] = 0.04  # Q_int
    b[:, 0, 4:] = 0.01  # other zones
    return ARXParams(
        a=np.full((nz, 1), 0.93),
        b=b,
        offset=np.zeros(nz),
        metrics={"note": "synthetic, hand-made"},
        meta={"source": "torchrl_bldg.generation.synthetic"},
    )


def _calendar() -> pd.DataFrame:
    start = pd.Timestamp(2021, *FIRST_DAY)
    idx = pd.date_range(start, periods=N_DAYS * C.STEPS_PER_DAY, freq="5min")
    dow = (FIRST_DAY_OF_WEEK + (np.arange(len(idx)) // C.STEPS_PER_DAY)) % 7
    return pd.DataFrame(
        {
            "month": idx.month.to_numpy(),
            "day": idx.day.to_numpy(),
            "hour": idx.hour.to_numpy(),
            "minute": idx.minute.to_numpy(),
            "day_of_week": dow,
            "weekday": (dow < 5).astype(int),
        }
    )


def _exogenous(cal: pd.DataFrame, rng: np.random.Generator) -> dict[str, np.ndarray]:
    n = len(cal)
    h = cal["hour"].to_numpy() + cal["minute"].to_numpy() / 60.0 + 2.5 / 60.0  # interval midpoint
    day = np.arange(n) // C.STEPS_PER_DAY
    day_offset = rng.normal(0.0, 1.0, N_DAYS)[day]
    T_out = 28.0 + day_offset + 4.5 * np.sin(2 * np.pi * (h - 9.0) / 24.0) + rng.normal(0.0, 0.1, n)
    clear = rng.uniform(0.5, 1.0, N_DAYS)[day]
    peaks = (13.0, 9.5, 12.5, 16.0)  # S, E, N, W
    amps = (3.0, 2.5, 1.0, 2.5)
    Q_solar = np.zeros((n, C.N_ZONES))
    sun = (h > 6.5) & (h < 20.0)
    for i, (pk, amp) in enumerate(zip(peaks, amps)):
        Q_solar[:, i] = sun * clear * amp * np.exp(-0.5 * ((h - pk) / 2.2) ** 2)
    occ = (cal["weekday"].to_numpy() > 0) & (h >= 7.0) & (h < 19.0)
    Q_int = np.where(occ[:, None], [1.5, 1.5, 1.5, 1.5, 4.0], [0.3, 0.3, 0.3, 0.3, 0.8])
    Q_int = Q_int * (1.0 + rng.normal(0.0, 0.02, (n, C.N_ZONES)))
    return {"T_out": T_out, "Q_solar": Q_solar, "Q_int": Q_int}


def _simulate(
    params: ARXParams, cal: pd.DataFrame, exo: dict[str, np.ndarray], actions
) -> tuple[np.ndarray, np.ndarray]:
    n = len(cal)
    T = np.full(C.N_ZONES, 26.0)
    Ts = np.zeros((n, C.N_ZONES))
    As = np.zeros((n, C.ACTION_DIM))
    hours = cal["hour"].to_numpy() + cal["minute"].to_numpy() / 60.0
    wd = cal["weekday"].to_numpy() > 0
    for k in range(n):
        a = actions(k, T, hours[k], wd[k])
        T = arx_step_numpy(params, T, a[:5], a[5], exo["T_out"][k], exo["Q_solar"][k], exo["Q_int"][k])
        Ts[k] = T
        As[k] = a
    return Ts, As


def synthetic_traces(seed: int = 0, params: ARXParams | None = None, noise_K: float = 0.0) -> dict[str, pd.DataFrame]:
    """``{"excitation": df, "baseline": df}`` in the dataset trace format (see module docstring).

    ``noise_K``: standard deviation [K] of white measurement noise added to the recorded zone
    temperatures ``T_1..T_5`` after the simulation (the controllers act on the noise-free state),
    from ``numpy.random.default_rng([seed, 1])`` (0: none; the traces are then those of earlier
    versions bit for bit). With noise the data are no longer exactly ARX, so fits on different
    days differ (as on the plant data)."""
    params = params if params is not None else synthetic_rom()
    rng = np.random.default_rng(seed)
    cal = _calendar()
    exo = _exogenous(cal, rng)
    rb = RuleBasedController()

    def baseline_action(k, T, hour, weekday):
        return rb({"T": T, "hour": hour, "weekday": weekday})

    low, high = np.asarray(C.ACTION_LOW), np.asarray(C.ACTION_HIGH)
    held = {"a": rng.uniform(low, high), "until": 0}

    def excitation_action(k, T, hour, weekday):
        if k >= held["until"]:
            held["a"] = rng.uniform(low, high)
            held["until"] = k + int(rng.integers(1, 36))
        a = held["a"].copy()
        # light feedback keeps the zones in the operating region (≈ 18–30 °C)
        a[:5] = np.where(T > 29.0, high[:5], np.where(T < 19.0, low[:5], a[:5]))
        return a

    traces = {}
    for name, policy in (("excitation", excitation_action), ("baseline", baseline_action)):
        Ts, As = _simulate(params, cal, exo, policy)
        df = cal.copy()
        df["T_out"] = exo["T_out"]
        for i in range(C.N_ZONES):
            df[f"T_{i + 1}"] = Ts[:, i]
            df[f"Q_solar_{i + 1}"] = exo["Q_solar"][:, i]
            df[f"Q_int_{i + 1}"] = exo["Q_int"][:, i]
            df[f"m_dot_{i + 1}"] = As[:, i]
        df["T_da"] = As[:, 5]
        df["T_attic"] = exo["T_out"] + 5.0
        traces[name] = df[list(TRACE_COLUMNS)]
    if noise_K:
        noise = np.random.default_rng([seed, 1])
        for name in ("excitation", "baseline"):
            df = traces[name].copy()
            cols = [f"T_{i + 1}" for i in range(C.N_ZONES)]
            df[cols] = df[cols].to_numpy() + noise.normal(0.0, float(noise_K), (len(df), C.N_ZONES))
            traces[name] = df
    return traces


def write_synthetic_dataset(
    folder: str | Path, seed: int = 0, noise_K: float = 0.0
) -> tuple[BuildingDataset, ARXParams]:
    """Write the synthetic dataset and ``rom.json`` into ``folder``; return them loaded back
    (``noise_K``: measurement noise of :func:`synthetic_traces`, recorded in ``dataset.json`` when set)."""
    folder = Path(folder)
    params = synthetic_rom()
    meta = {"site": "synthetic", "generator": "torchrl_bldg.generation.synthetic", "seed": seed}
    if noise_K:
        meta["measurement_noise_K"] = float(noise_K)
    write_dataset(folder, synthetic_traces(seed, params, noise_K), meta)
    params.save(folder / "rom.json")
    return BuildingDataset.load(folder), ARXParams.load(folder / "rom.json")
