"""DR events lie inside their day: DREvent refuses anything else with a one-line ValueError, and
neither the training sampler nor the evaluation cases can produce such an event."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrl_bldg.building import constants as C
from torchrl_bldg.data.dr import (
    DR_MAX_DURATION_STEPS,
    DR_START_MAX_STEP,
    DR_START_MIN_STEP,
    DREvent,
    EpisodeSpec,
    dr_mask_series,
    evaluation_cases,
    p_bar_series,
    sample_dr_batch,
    sample_dr_event,
)

N = C.STEPS_PER_DAY  # 288


@pytest.mark.parametrize(
    "start, duration, p_limit, match",
    [
        (
            280,
            100,
            40.0,
            r"start=280 \(23:20\) \+ duration=100 ends at step 380, past "
            r"the end of its day.*start \+ duration <= 288.*duration <= 8",
        ),
        (250, 48, 50.0, r"ends at step 298, past the end of its day"),
        (1, 288, 40.0, r"ends at step 289"),
        (287, 2, 40.0, r"ends at step 289"),
        (-1, 10, 40.0, r"start step -1 is outside 0\.\.287"),
        (288, 1, 40.0, r"start step 288 is outside 0\.\.287"),
        (100, 0, 40.0, r"duration must be at least 1 step, got 0"),
        (100, -5, 40.0, r"duration must be at least 1 step, got -5"),
        (100.5, 10, 40.0, r"start must be a whole number of 5-minute steps, got 100\.5"),
        (100, 2.5, 40.0, r"duration must be a whole number"),
        (100, float("nan"), 40.0, r"duration must be a whole number"),
        (100, 10, 0.0, r"finite positive number of kW, got 0\.0"),
        (100, 10, -3.0, r"finite positive number of kW"),
        (100, 10, float("nan"), r"finite positive number of kW, got nan"),
        (100, 10, float("inf"), r"finite positive number of kW, got inf"),
    ],
)
def test_event_outside_the_day_or_malformed_is_refused(start, duration, p_limit, match):
    with pytest.raises(ValueError, match=match) as e:
        DREvent(start=start, duration=duration, p_limit=p_limit)
    assert "\n" not in str(e.value)


def test_events_inside_the_day_are_accepted_whole():
    for start, duration in ((0, 1), (0, N), (240, 48), (287, 1), (216, 48)):
        ev = DREvent(start=start, duration=duration, p_limit=35.0)
        assert ev.start + ev.duration <= N
        spec = EpisodeSpec(8, 2, ev)
        assert spec.label.endswith(f"DR@{start}+{duration}<35.0kW")
        # the label's duration is the one the series apply (nothing cut at midnight)
        assert int(dr_mask_series(ev).sum()) == duration
        assert int((p_bar_series(ev)[:N] == 35.0).sum()) == duration
    ev = DREvent(start=np.int64(150), duration=40.0, p_limit=np.float32(35.0))  # whole numbers of other types
    assert (ev.start, ev.duration) == (150, 40) and type(ev.start) is int and type(ev.duration) is int


def test_the_papers_distribution_cannot_leave_the_day():
    """Start in [11:00, 18:00], d = 120 (χ + 1) min ≤ 240 min: the latest event ends at 22:00."""
    assert (DR_START_MIN_STEP, DR_START_MAX_STEP) == (11 * 12, 18 * 12)
    assert DR_MAX_DURATION_STEPS == 48
    assert DR_START_MAX_STEP + DR_MAX_DURATION_STEPS <= N
    # from_chi over the whole χ range, at the latest start
    for chi in (0.0, 0.5, np.nextafter(1.0, 0.0)):
        ev = DREvent.from_chi(DR_START_MAX_STEP, float(chi))
        assert 24 <= ev.duration <= DR_MAX_DURATION_STEPS and ev.start + ev.duration <= N


def test_training_sampler_stays_inside_the_day():
    g = torch.Generator().manual_seed(0)
    has, start, duration, p_limit = sample_dr_batch(g, 200_000)
    assert 0.45 < float(has.float().mean()) < 0.55
    s, d, p = start[has], duration[has], p_limit[has]
    assert int(s.min()) == DR_START_MIN_STEP and int(s.max()) == DR_START_MAX_STEP
    assert int(d.min()) >= 24 and int(d.max()) <= DR_MAX_DURATION_STEPS
    assert int((s + d).max()) <= N
    assert bool(((p >= 30.0) & (p <= 50.0)).all())
    assert bool((start[~has] == 0).all() and (duration[~has] == 0).all())
    # every drawn event is a valid DREvent (a sample of them: construction checks each one)
    for i in torch.nonzero(has).flatten()[:2000].tolist():
        DREvent(int(start[i]), int(duration[i]), float(p_limit[i]))
    # the scalar sampler too
    rng = np.random.default_rng(1)
    events = [e for e in (sample_dr_event(rng) for _ in range(5000)) if e is not None]
    assert len(events) > 2000
    assert max(e.start + e.duration for e in events) <= N
    assert min(e.start for e in events) >= DR_START_MIN_STEP and max(e.start for e in events) <= DR_START_MAX_STEP


def test_evaluation_cases_stay_inside_the_day():
    for seed in (2026, 0, 1, 7, 12345):
        cases = evaluation_cases(seed=seed)
        assert len(cases) == 20
        events = [c.dr for c in cases if c.dr is not None]
        assert len(events) == 10
        for ev in events:
            assert DR_START_MIN_STEP <= ev.start <= DR_START_MAX_STEP
            assert 1 <= ev.duration <= DR_MAX_DURATION_STEPS
            assert ev.start + ev.duration <= N
            assert math.isfinite(ev.p_limit) and 30.0 <= ev.p_limit <= 50.0
