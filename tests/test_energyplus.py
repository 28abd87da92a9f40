"""The real EnergyPlus plant: actuation works, bad weather files and bad controllers fail cleanly."""

import re
import time
from pathlib import Path

import numpy as np
import pytest

from torchrl_bldg.building import constants as C
from torchrl_bldg.control.rule_based import RuleBasedController
from torchrl_bldg.energyplus.cosim import CosimulationError, EPWError, run_cosimulation
from torchrl_bldg.energyplus.model import build_actuated_model

SHORT = (7, 17, 7, 18)  # Monday + Tuesday: a warm-up plus 576 steps, about a second of EnergyPlus


class Constant:
    def __init__(self, frac_flow: float, T_da: float):
        self.a = np.concatenate(
            [np.array(C.M_DOT_MIN) + frac_flow * (np.array(C.M_DOT_MAX) - np.array(C.M_DOT_MIN)), [T_da]]
        )

    def __call__(self, obs):
        return self.a


@pytest.fixture(scope="module")
def open_loop():
    cold = run_cosimulation(Constant(0.8, 10.0), run_period=SHORT).trace
    warm = run_cosimulation(Constant(0.0, 16.0), run_period=SHORT).trace
    return cold, warm


def test_actuated_model_structure():
    m = build_actuated_model()
    assert set(m["ZoneHVAC:IdealLoadsAirSystem"]) == {f"{z} Ideal Loads" for z in C.ZONE_NAMES}
    assert "AirLoopHVAC" not in m and "Fan:ConstantVolume" not in m
    assert m["Timestep"]["Timestep 1"]["number_of_timesteps_per_hour"] == 12
    rp = m["RunPeriod"]["Run Period"]
    assert (rp["begin_month"], rp["begin_day_of_month"], rp["end_month"], rp["end_day_of_month"]) == (6, 30, 8, 10)


def test_more_flow_at_lower_T_da_cools_every_zone(open_loop):
    cold, warm = open_loop
    assert len(cold) == 2 * C.STEPS_PER_DAY
    zones = [f"T_{i}" for i in range(1, 6)]
    # from the second hour on (first-step transients aside) every zone is colder with more, colder air
    diff = (warm[zones] - cold[zones]).iloc[12:]
    assert (diff.min() > 0.5).all(), diff.min()
    assert (cold[zones].mean() < 20.0).all() and (warm[zones].mean() > 22.0).all()
    # the actuated values are what the trace records, and exogenous series do not depend on the actions
    assert np.allclose(cold["T_da"], 10.0) and np.allclose(cold["m_dot_5"], 0.32 + 0.8 * 2.88)
    assert np.allclose(cold["T_out"], warm["T_out"])
    assert np.allclose(cold[[f"Q_solar_{i}" for i in range(1, 6)]], warm[[f"Q_solar_{i}" for i in range(1, 6)]])
    # internal gains are exogenous (fixed occupant sensible fraction, see energyplus/model.py)
    q = [f"Q_int_{i}" for i in range(1, 6)]
    assert np.allclose(cold[q], warm[q], atol=1e-9)


def test_trace_calendar_grid(open_loop):
    cold, _ = open_loop
    minutes = cold["hour"] * 60 + cold["minute"]
    assert minutes.tolist() == list(range(0, 1440, 5)) * 2
    assert cold["day"].tolist() == [17] * 288 + [18] * 288
    assert set(cold["day_of_week"]) == {0, 1} and cold["weekday"].all()


def test_rule_based_keeps_zones_near_band():
    tr = run_cosimulation(RuleBasedController(), run_period=SHORT).trace
    occ = (tr["weekday"] == 1) & (tr["hour"] >= 9) & (tr["hour"] < 19)
    T = tr.loc[occ, [f"T_{i}" for i in range(1, 6)]]
    assert (T.mean() > 22.5).all() and (T.mean() < 25.5).all()


@pytest.mark.parametrize(
    "bad, match",
    [
        (lambda obs: np.ones(5), "shape"),
        (
            lambda obs: np.array([np.nan] * 6) if obs["step_of_day"] == 100 and not obs["warmup"] else np.full(6, 1.0),
            "non-finite",
        ),
        (lambda obs: "cold please", "non-numeric"),
    ],
)
def test_bad_controller_stops_cleanly(bad, match):
    with pytest.raises(CosimulationError, match=match) as e:
        run_cosimulation(bad, run_period=SHORT)
    assert "step" in str(e.value)


def test_missing_and_malformed_weather(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        run_cosimulation(RuleBasedController(), epw=tmp_path / "nope.epw", run_period=SHORT)
    bad = tmp_path / "bad.epw"
    bad.write_text("this is not a weather file\n" * 50)
    with pytest.raises(EPWError, match="LOCATION"):
        run_cosimulation(RuleBasedController(), epw=bad, run_period=SHORT)
    from torchrl_bldg.energyplus.model import weather_path

    lines = weather_path("USA_FL_Tampa.Intl.AP.722110_TMY3.epw").read_text().splitlines()
    lines[200] = ",".join(lines[200].split(",")[:10])
    trunc = tmp_path / "trunc.epw"
    trunc.write_text("\n".join(lines))
    with pytest.raises(EPWError, match="line 201 has 10 fields"):
        run_cosimulation(RuleBasedController(), epw=trunc, run_period=SHORT)


def _tampa_lines():
    from torchrl_bldg.energyplus.model import weather_path

    return weather_path("USA_FL_Tampa.Intl.AP.722110_TMY3.epw").read_text().splitlines()


def test_epw_cut_mid_file_says_where_it_ends_and_what_is_missing(tmp_path):
    from torchrl_bldg.energyplus.cosim import check_epw

    lines = _tampa_lines()
    assert check_epw("USA_FL_Tampa.Intl.AP.722110_TMY3.epw").name.startswith("USA_FL_Tampa")
    cut = tmp_path / "cut.epw"
    cut.write_text("\n".join(lines[: 8 + 4413]) + "\n")  # 183 days + 21 hours of Jan 1 .. Jul 3
    with pytest.raises(EPWError) as e:
        check_epw(cut)
    msg = str(e.value)
    assert "file ends after line 4421 (07/03 hour 21) with 4413 records" in msg
    assert "needs 8760" in msg and "the last day is incomplete: 24 records needed, found 21" in msg

    # cut at a whole day: the day count is fine, the data period (1/1 - 12/31) is not
    cut.write_text("\n".join(lines[: 8 + 24 * 100]) + "\n")
    with pytest.raises(
        EPWError,
        match=r"ends after line 2408 \(04/10 hour 24\) with 2400 records; .* needs 8760; the last day is complete",
    ):
        check_epw(cut)

    # cut inside the last line: names the line, the record and the fields that are missing
    cut.write_text("\n".join(lines[: 8 + 4413] + [",".join(lines[8 + 4413].split(",")[:12])]))
    with pytest.raises(
        EPWError,
        match=r"file ends mid-record: line 4422 \(07/03 hour 22\) has 12 of 35 fields, the last is "
        r"field 12 \(Extraterrestrial Direct Normal Radiation\); field 13 \(Horizontal Infrared",
    ):
        check_epw(cut)


def test_epw_bad_record_names_line_and_field(tmp_path):
    from torchrl_bldg.energyplus.cosim import check_epw

    lines = _tampa_lines()
    bad = tmp_path / "bad.epw"
    short = list(lines)
    short[200] = ",".join(short[200].split(",")[:10])
    bad.write_text("\n".join(short))
    with pytest.raises(
        EPWError,
        match=(
            r"line 201 has 10 fields, EPW weather records need 35: field "
            r"11 \(Extraterrestrial Horizontal Radiation\) to field 35"
        ),
    ):
        check_epw(bad)
    f = lines[300].split(",")
    f[6] = "warm"
    bad.write_text("\n".join(lines[:300] + [",".join(f)] + lines[301:]))
    with pytest.raises(EPWError, match=r"line 301 field 7 \(Dry Bulb Temperature\) is 'warm', not a number"):
        check_epw(bad)
    bad.write_text("\n".join(lines[:300] + lines[301:]))  # one hour dropped mid-file
    with pytest.raises(EPWError, match=r"line 301 \(01/13 hour 6\) follows hour 4 on line 300: a record is missing"):
        check_epw(bad)


def _with_field(tmp_path, edits, name="edited.epw"):
    """A copy of the Tampa file with ``(line number, field number, text)`` edits."""
    lines = _tampa_lines()
    for line_no, k, text in edits:
        f = lines[line_no - 1].split(",")
        f[k - 1] = text
        lines[line_no - 1] = ",".join(f)
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


# line 301 is the record of 01/13 hour 5; line 945 the one of 02/09 hour 1
@pytest.mark.parametrize(
    "k, text, why",
    [
        (7, "1e6", r"outside -70 < value < 70 degC \(or 99.9 = missing\)"),  # EnergyPlus replaces it silently
        (7, "70", r"outside -70 < value < 70 degC"),
        (8, "-70", r"outside -70 < value < 70 degC"),
        (9, "110.5", r"outside 0 <= value <= 110 % \(or 999 = missing\)"),
        (10, "31000", r"outside 31000 < value < 120000 Pa \(or 999999 = missing\)"),
        (10, "120000", r"outside 31000 < value < 120000 Pa"),
        (11, "-1", r"outside 0 <= value < 9999 Wh/m2 \(or 9999 = missing\)"),
        (13, "10000", r"outside 0 <= value < 9999 Wh/m2"),
        (14, "-5", r"outside 0 <= value < 9999 Wh/m2"),
        (15, "12345", r"outside 0 <= value < 9999 Wh/m2"),
        (16, "-0.5", r"outside 0 <= value < 9999 Wh/m2"),
        (17, "1000000", r"outside 0 <= value < 999900 lux \(or 999900..999999 = missing\)"),
        (18, "-1", r"outside 0 <= value < 999900 lux"),
        (19, "-1", r"outside 0 <= value < 999900 lux"),
        (20, "-1", r"outside 0 <= value Cd/m2"),
        (21, "360.5", r"outside 0 <= value <= 360 deg \(or 999 = missing\)"),
        (22, "40.1", r"outside 0 <= value <= 40 m/s \(or 999 = missing\)"),
        (22, "-0.1", r"outside 0 <= value <= 40 m/s"),
        (23, "11", r"outside 0 <= value <= 10 tenths \(or 99 = missing\)"),
        (24, "-1", r"outside 0 <= value <= 10 tenths"),
        (2, "13", r"outside 1 <= value <= 12"),
        (3, "32", r"outside 1 <= value <= 31"),
        (5, "61", r"outside 0 <= value <= 60"),
        (27, "5", r"neither 0 \(observation made\) nor 9 \(missing\)"),
        (7, "nan", r"not a finite number"),
        (25, "inf", r"not a finite number"),
        (14, "sunny", r"not a number"),  # was: 'EnergyPlus exited with code 1' when the run reached the hour
        (12, "", r"not a number"),
        (1, "1990.5", r"not an integer"),
        (5, "0.5", r"not an integer"),
        (26, "high", r"not a number"),
        (29, "wet", r"not a number"),
        (30, "?", r"not a number"),
        (31, "x", r"not a number"),
        (32, "x", r"not a number"),
        (33, "True", r"not a number"),
        (34, "x", r"not a number"),
        (35, "x", r"not a number"),
    ],
)
def test_epw_values_are_type_and_range_checked(tmp_path, k, text, why):
    from torchrl_bldg.energyplus.cosim import EPW_FIELDS, check_epw

    bad = _with_field(tmp_path, [(301, k, text)])
    with pytest.raises(EPWError) as e:
        check_epw(bad)
    msg = str(e.value)
    assert "\n" not in msg
    prefix = re.escape(f"line 301 field {k} ({EPW_FIELDS[k - 1]}) is {text!r}, ")
    assert re.search(prefix + why, msg), msg
    if k > 5:  # the record's date is named too
        assert msg.endswith("; record 01/13 hour 5"), msg


def test_epw_day_of_month_and_weather_codes(tmp_path):
    from torchrl_bldg.energyplus.cosim import check_epw

    with pytest.raises(EPWError, match=r"line 945 field 3 \(Day\) is '30', past the end of month 2 \(29 days\)"):
        check_epw(_with_field(tmp_path, [(945, 3, "30")]))
    # weather codes are read (9 digits) only where an observation was made (field 27 = 0)
    check_epw(_with_field(tmp_path, [(301, 28, "12")]))  # field 27 is 9: codes unused
    check_epw(_with_field(tmp_path, [(301, 27, "0"), (301, 28, "919999999")]))
    with pytest.raises(EPWError, match=r"line 301 field 28 \(Present Weather Codes\) is '12', not 9 digits"):
        check_epw(_with_field(tmp_path, [(301, 27, "0"), (301, 28, "12")]))


@pytest.mark.parametrize(
    "k, text",
    [
        (7, "99.9"), (8, "99.9"), (9, "999"), (10, "999999"), (10, "999999."), (11, "9999"), (13, "9999"),
        (14, "9999"), (15, "9999"), (16, "9999"), (17, "999900"), (17, "999999"), (18, "999950"), (19, "999999"),
        (20, "9999"), (20, "98900"), (21, "999"), (22, "999"), (23, "99"), (24, "99"), (25, "9999"), (26, "77777"),
        (26, "99999"), (29, "999"), (30, ".999"), (31, "999"), (32, "99"), (33, "999"), (34, "999"), (35, "99"),
        (7, "-69.9"), (7, "69.9"), (9, "110"), (9, "0"), (10, "31000.5"), (21, "360"), (22, "40"), (23, "10"),
        (5, "60"), (6, "any flags"), (2, "01"),
    ],
)  # fmt: skip
def test_epw_missing_values_and_limits_the_dictionary_allows(tmp_path, k, text):
    from torchrl_bldg.energyplus.cosim import check_epw

    check_epw(_with_field(tmp_path, [(301, k, text)]))


def test_epw_reports_the_earliest_problem_and_accepts_every_shipped_file(tmp_path):
    from pyenergyplus.dataset import weatherdir

    from torchrl_bldg.energyplus.cosim import check_epw

    # a bad value late in the file, a bad one earlier, a missing hour later still
    p = _with_field(tmp_path, [(5000, 14, "x"), (700, 7, "1e6")])
    lines = p.read_text().splitlines()
    del lines[6000 - 1]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(EPWError, match=r"line 700 field 7 \(Dry Bulb Temperature\) is '1e6'"):
        check_epw(p)
    for f in sorted(Path(weatherdir).glob("*.epw")):  # real TMY3 files: all pass
        check_epw(f)


def test_epw_check_is_fast():
    """It runs before every simulation: the whole 8,760-record file in well under a second."""
    from torchrl_bldg.energyplus.cosim import check_epw

    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        check_epw("USA_FL_Tampa.Intl.AP.722110_TMY3.epw")
        times.append(time.perf_counter() - t0)
    assert min(times) < 0.5, times


def test_out_of_range_weather_stops_before_energyplus_runs(tmp_path):
    bad = _with_field(tmp_path, [(8 + 24 * 197 + 13, 7, "1e6")])  # July 17, 13:00: inside SHORT's period
    t0 = time.perf_counter()
    with pytest.raises(EPWError, match=r"field 7 \(Dry Bulb Temperature\) is '1e6', outside"):
        run_cosimulation(RuleBasedController(), epw=bad, run_period=SHORT, workdir=tmp_path / "eplus")
    assert time.perf_counter() - t0 < 5 and not (tmp_path / "eplus" / "eplusout.err").exists()
