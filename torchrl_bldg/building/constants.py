"""Physical constants and bounds of the five-zone control problem (PROBLEM.md §3, paper §V-A).

Zone numbering (1-based in the paper, 0-based in arrays):
1 = Perimeter_ZN_1 (south), 2 = Perimeter_ZN_2 (east), 3 = Perimeter_ZN_3 (north),
4 = Perimeter_ZN_4 (west), 5 = Core_ZN.
"""

from __future__ import annotations

N_ZONES: int = 5
ZONE_NAMES: tuple[str, ...] = (
    "Perimeter_ZN_1",
    "Perimeter_ZN_2",
    "Perimeter_ZN_3",
    "Perimeter_ZN_4",
    "Core_ZN",
)
ZONE_LABELS: tuple[str, ...] = ("south", "east", "north", "west", "core")

#: control step in hours (5 minutes)
DT_HOURS: float = 5.0 / 60.0
STEPS_PER_HOUR: int = 12
STEPS_PER_DAY: int = 288

#: action = [m_dot_1..m_dot_5 (kg/s), T_da (°C)]
ACTION_DIM: int = N_ZONES + 1
M_DOT_MIN: tuple[float, ...] = (0.22, 0.22, 0.22, 0.22, 0.32)
M_DOT_MAX: tuple[float, ...] = (2.2, 2.2, 2.2, 2.2, 3.2)
T_DA_MIN: float = 10.0
T_DA_MAX: float = 16.0
ACTION_LOW: tuple[float, ...] = M_DOT_MIN + (T_DA_MIN,)
ACTION_HIGH: tuple[float, ...] = M_DOT_MAX + (T_DA_MAX,)

#: HVAC power model P = a (T_out - T_da) Σṁ + b (Σṁ)^3 + c  [kW]
POWER_A: float = 1.0
POWER_B: float = 0.0076
POWER_C: float = 4.8865

#: specific heat used in Q_HVAC = C_p ṁ (T - T_da) (paper eq. 7)
C_P: float = 1.0

#: comfort bands [°C]
COMFORT_OCCUPIED: tuple[float, float] = (23.0, 25.0)
COMFORT_UNOCCUPIED: tuple[float, float] = (22.0, 28.0)
#: occupied hours on weekdays, [start, end) in hours of the day
OCCUPIED_HOURS: tuple[float, float] = (7.0, 19.0)

#: cost weights w = [discomfort, energy, DR violation]
W_NORMAL: tuple[float, float, float] = (0.7, 0.2, 0.1)
W_DR: tuple[float, float, float] = (0.5, 0.0, 0.5)
#: monetizing factors κ
KAPPA: tuple[float, float, float] = (1.0, 1.0, 1.0)
#: power limit outside DR events [kW]
P_BAR_NORMAL: float = 80.0
#: DR announcement horizon = observation look-ahead K [steps]
DR_NOTICE_STEPS: int = 48

# ----------------------------------------------------------------------------- observation layout
#: T_out history length = P̄ look-ahead of the observation = DR notice [steps]
OBS_HISTORY: int = DR_NOTICE_STEPS
#: the pieces of the observation vector, in order, with their widths (named once, here):
#: zone temperatures, T_out history, time features [weekday, sin, cos of the hour],
#: P̄ look-ahead, step of day, cost weights w_t = [w_D, w_E, w_V]
OBS_PIECES: tuple[tuple[str, int], ...] = (
    ("T_zone", N_ZONES),
    ("T_out_hist", OBS_HISTORY),
    ("time_features", 3),
    ("p_bar", OBS_HISTORY),
    ("step_frac", 1),
    ("weights", 3),
)


def _obs_slices() -> dict[str, slice]:
    out, start = {}, 0
    for name, width in OBS_PIECES:
        out[name] = slice(start, start + width)
        start += width
    return out


#: slot of each piece in the observation vector
OBS_SLICES: dict[str, slice] = _obs_slices()
#: size of the observation vector (the input of every policy): 108
OBS_DIM: int = sum(width for _, width in OBS_PIECES)
#: single slots inside "time_features"
OBS_WEEKDAY: int = OBS_SLICES["time_features"].start
OBS_SIN_HOUR: int = OBS_WEEKDAY + 1
OBS_COS_HOUR: int = OBS_WEEKDAY + 2
#: the single slot of "step_frac"
OBS_STEP_FRAC: int = OBS_SLICES["step_frac"].start
