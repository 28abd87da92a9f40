"""The real EnergyPlus plant: actuation works, bad weather files and bad controllers fail cleanly."""

import numpy as np
import pytest

from torchrl_bldg.building import constants as C
from torchrl_bldg.control.rule_based import RuleBasedController
from torchrl_bldg.energyplus.cosim import CosimulationError, EPWError, run_cosimulation
from torchrl_bldg.energyplus.model import build_actuated_model

SHORT = (7, 17, 7, 18)  # Monday + Tuesday: a warm-up plus 576 steps, about a second of EnergyPlus


class Constant:
    def __init__(self, frac_flow: float, T_da: float):
        self.a = np.concatenate([np.array(C.M_DOT_MIN) + frac_flow * (np.array(C.M_DOT_MAX) - np.array(C.M_DOT_MIN)), [T_da]])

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
        (lambda obs: np.array([np.nan] * 6) if obs["step_of_day"] == 100 and not obs["warmup"] else np.full(6, 1.0), "non-finite"),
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
    with pytest.raises(EPWError, match=r"ends after line 2408 \(04/10 hour 24\) with 2400 records; .* needs 8760; the last day is complete"):
        check_epw(cut)

    # cut inside the last line: names the line, the record and the fields that are missing
    cut.write_text("\n".join(lines[: 8 + 4413] + [",".join(lines[8 + 4413].split(",")[:12])]))
    with pytest.raises(EPWError, match=r"file ends mid-record: line 4422 \(07/03 hour 22\) has 12 of 35 fields, the last is "
                       r"field 12 \(Extraterrestrial Direct Normal Radiation\); field 13 \(Horizontal Infrared"):
        check_epw(cut)


def test_epw_bad_record_names_line_and_field(tmp_path):
    from torchrl_bldg.energyplus.cosim import check_epw

    lines = _tampa_lines()
    bad = tmp_path / "bad.epw"
    short = list(lines)
    short[200] = ",".join(short[200].split(",")[:10])
    bad.write_text("\n".join(short))
    with pytest.raises(EPWError, match=r"line 201 has 10 fields, EPW weather records need 35: field 11 \(Extraterrestrial Horizontal Radiation\) to field 35"):
        check_epw(bad)
    f = lines[300].split(",")
    f[6] = "warm"
    bad.write_text("\n".join(lines[:300] + [",".join(f)] + lines[301:]))
    with pytest.raises(EPWError, match=r"line 301 field 7 \(Dry Bulb Temperature\) is 'warm', not a number"):
        check_epw(bad)
    bad.write_text("\n".join(lines[:300] + lines[301:]))  # one hour dropped mid-file
    with pytest.raises(EPWError, match=r"line 301 \(01/13 hour 6\) follows hour 4 on line 300: a record is missing"):
        check_epw(bad)
