"""Column vocabulary of a plant trace (one row per 5-minute control interval).

``month, day, hour, minute`` give the interval's start; ``T_1..T_5`` (and ``T_attic``) are
temperatures at its end; ``m_dot_*``, ``T_da`` are the actions applied during it;
``T_out``, ``Q_solar_*``, ``Q_int_*`` are its interval values.
"""

from __future__ import annotations

from ..building import constants as C

_Z = range(1, C.N_ZONES + 1)
#: column name → unit, in file order
TRACE_UNITS: dict[str, str] = {
    "month": "-",
    "day": "-",
    "hour": "h",
    "minute": "min",
    "day_of_week": "0=Mon..6=Sun",
    "weekday": "1 if Mon-Fri",
    "T_out": "degC",
    **{f"T_{i}": "degC" for i in _Z},
    **{f"Q_solar_{i}": "kW" for i in _Z},
    **{f"Q_int_{i}": "kW" for i in _Z},
    **{f"m_dot_{i}": "kg/s" for i in _Z},
    "T_da": "degC",
    "T_attic": "degC",
}
TRACE_COLUMNS: tuple[str, ...] = tuple(TRACE_UNITS)
