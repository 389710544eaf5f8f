"""The batch simulator against the scalar loop (issue 11, part 1): the same flight model,
the companion's own guidance objects in a Python loop on one side, numpy arrays of many
flights on the other, the same random draws; every flight must come out the same, switch
for switch, to 1e-9."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from companion.config import flight_model, parse_scenario
from companion.core.batch import _Line, fly_batch
from companion.core.flight_model import Dispersion, SampleDraws, draw_flights
from companion.core.plan import plan_scenario
from companion.core.reference import OUTCOMES, as_arrays, fly_references
from tests.helpers import bent_case, case1, curved_case

TOL = 1e-9


def run_both(doc: dict, disp: Dispersion, n: int, seed: int):
    """(scalar records, batch result) of n flights of doc, on the same draws."""
    model = flight_model(parse_scenario(doc))

    def fresh():
        rng = np.random.default_rng(seed)
        params = draw_flights(model, disp, rng, n)
        noise = bool(model.noise_rad or disp.bearing_noise_rad)
        drop = bool(model.dropout or disp.dropout)
        return params, SampleDraws([rng], [n], model.window, noise, drop)

    params, draws = fresh()
    refs = fly_references(model, disp, params, draws)
    params, draws = fresh()
    return refs, fly_batch(model, disp, params, draws, record=True)


def assert_same(refs, res) -> None:
    arrays = as_arrays(refs)
    np.testing.assert_array_equal(arrays["outcome"], res.outcome)
    np.testing.assert_array_equal(arrays["segments"], res.segments)
    for key in ("end_t_s", "final_clearance_m", "final_heading_rad", "min_clearance_m"):
        np.testing.assert_allclose(getattr(res, key), arrays[key], rtol=0, atol=TOL,
                                   err_msg=key)
    for i, ref in enumerate(refs):
        got = res.switches[i]
        assert [(s[1], s[2]) for s in got] == [(s[1], s[2]) for s in ref.switches], i
        for a, b in zip(ref.switches, got, strict=True):
            assert abs(a[0] - b[0]) <= TOL                     # the same tick
            assert max(abs(a[k] - b[k]) for k in (3, 4, 5)) <= TOL, (i, a, b)


def test_a_noisy_case_1_flight_for_flight():
    disp = Dispersion(bearing_noise_rad=math.radians(0.5), dropout=0.05, velocity_tau_s=0.1,
                      start_position_m=0.05, wind_m_s=0.1)
    refs, res = run_both(case1(), disp, 6, 3)
    assert_same(refs, res)
    assert all(r.outcome == "completed" for r in refs)
    assert len({round(r.final_clearance_m, 6) for r in refs}) == 6     # six different flights


@st.composite
def scenarios(draw):
    n_b = draw(st.integers(3, 7))
    spacing = draw(st.floats(3.0, 8.0))
    y0 = draw(st.floats(0.5, 2.0))
    fov = draw(st.floats(50.0, 80.0))
    # eq. 1 at the start: the look angle to beacon 1 (5 m ahead) inside (0, fov), 1 deg in
    theta1 = math.degrees(math.atan2(y0, 5.0))
    alpha1 = draw(st.floats(5.0, min(30.0, fov - theta1 - 1.0)))
    doc = {
        "beacons": [{"id": i + 1, "north_m": 5.0 + spacing * i, "east_m": 0.0}
                    for i in range(n_b)],
        "vehicle": {"start": {"north_m": 0.0, "east_m": -y0, "altitude_m": 2.0},
                    "speed_m_s": draw(st.floats(1.0, 3.0)),
                    "velocity_tau_s": draw(st.sampled_from([0.0, 0.2]))},
        "guidance": {"fov_deg": fov,
                     "initial_heading_deg": alpha1,
                     "course_ki_1_s": draw(st.sampled_from([0.0, 2.0])),
                     "bias_window_s": draw(st.sampled_from([0.0, 1.0]))},
        "sim": {},
    }
    if draw(st.booleans()):
        doc["sim"]["failed_beacons"] = [draw(st.integers(2, n_b - 1))]
    if draw(st.booleans()):
        a = draw(st.floats(1.0, 6.0))
        doc["sim"]["sensor_blackout"] = [{"start_s": a, "end_s": a + draw(st.floats(0.1, 4.0))}]
    if draw(st.booleans()):
        doc["sim"]["sensor_rate_hz"] = 25
    if draw(st.booleans()):             # a corner after beacon c, each corner's own share
        c = draw(st.integers(2, n_b - 1))
        a = math.radians(draw(st.floats(-20.0, 40.0)))
        bs = doc["beacons"]
        for b in bs:
            b["wall_deg"] = 0.0
        for k, b in enumerate(bs[c:], start=1):
            b["north_m"] = bs[c - 1]["north_m"] + spacing * k * math.cos(a)
            b["east_m"] = spacing * k * math.sin(a)
            b["wall_deg"] = math.degrees(a)
        doc["guidance"]["corner_turn_fraction"] = draw(st.sampled_from([0.0, 0.5, "auto"]))
    return doc


@st.composite
def dispersions(draw):
    keys = {
        "start_position_m": st.floats(0.0, 0.3),
        "start_heading_rad": st.floats(0.0, 0.2),
        "speed_fraction": st.floats(0.0, 0.2),
        "bearing_noise_rad": st.floats(0.0, 0.02),
        "bearing_bias_rad": st.floats(0.0, 0.05),
        "dropout": st.floats(0.0, 0.3),
        "sensor_latency_s": st.floats(0.0, 0.06),
        "velocity_tau_s": st.one_of(st.floats(0.0, 0.4), st.tuples(st.floats(0.0, 0.2),
                                                                   st.floats(0.2, 0.6))),
        "yaw_lag_s": st.floats(0.0, 0.2),
        "wind_m_s": st.floats(0.0, 0.5),
        "beacon_survey_m": st.floats(0.0, 0.3),
        "beacon_failure_probability": st.floats(0.0, 0.3),
    }
    chosen = draw(st.lists(st.sampled_from(sorted(keys)), unique=True, max_size=6))
    return Dispersion(**{k: draw(keys[k]) for k in chosen})


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(doc=scenarios(), disp=dispersions(), seed=st.integers(0, 2**32 - 1))
def test_batch_is_the_scalar_loop_on_drawn_layouts_and_dispersions(doc, disp, seed):
    refs, res = run_both(doc, disp, 3, seed)
    assert_same(refs, res)


def test_failed_flights_are_flights_too():
    """Every beacon dead after the first: the vehicle loses the first with none in view,
    holds, and the hold times out; a start inside the floor ends at once."""
    doc = case1(sim={"failed_beacons": [2, 3, 4, 5]})
    refs, res = run_both(doc, Dispersion(), 2, 0)
    assert_same(refs, res)
    assert [r.outcome for r in refs] == ["sensor_lost"] * 2
    doc = case1(guidance={"fov_deg": 70, "initial_heading_deg": 20, "min_clearance_m": 0.9})
    refs, res = run_both(doc, Dispersion(start_position_m=0.5), 16, 0)
    assert_same(refs, res)
    outcomes = [OUTCOMES[k] for k in res.outcome]
    assert "too_close" in outcomes and "completed" in outcomes
    for r in refs:
        if r.outcome == "too_close":
            assert r.final_clearance_m < 0.9 and r.end_t_s == 0.0 and r.segments == 0


def test_a_strong_wind_saturates_the_cross_track_hold_in_the_batch_too():
    """A 1 m/s drift across a 2 m/s flight: the cross-track hold's correction reaches its
    30 deg limit (the batch works the corrected course out as a rotation, and the limit
    apart), and some flights end too close to the wall: the batch flies them as the
    scalar loop does."""
    refs, res = run_both(case1(), Dispersion(wind_m_s=1.0), 6, 5)
    assert_same(refs, res)
    assert {"completed", "too_close"} <= {r.outcome for r in refs}


def test_a_corner_and_a_long_sliding_window():
    """Across a 30 deg corner (the core carries the heading into the new frame:
    corner_turn_fraction 0), across the corners of a curve each turning its own share
    (the default, "auto": a fraction per piece), and a layout longer than the camera
    reports (its window slides with the active beacon)."""
    disp = Dispersion(bearing_noise_rad=math.radians(0.3), dropout=0.05,
                      beacon_failure_probability=0.1)
    carried = bent_case(30.0, guidance={"fov_deg": 70, "initial_heading_deg": 20,
                                        "corner_turn_fraction": 0.0})
    refs, res = run_both(carried, disp, 4, 11)
    assert_same(refs, res)
    assert any(r.outcome == "completed" and r.segments >= 9 for r in refs)
    curve = curved_case(13, 6.0, every=3, speed_m_s=2.0)
    corners = parse_scenario(curve).corner_schedule()
    assert len({c.share for c in corners}) == 4 and min(c.share for c in corners) > 0.5
    assert any(c.deferred for c in corners)            # some taken at the next switch
    refs_t, res_t = run_both(curve, disp, 4, 11)
    assert_same(refs_t, res_t)
    assert any(r.outcome == "completed" and r.segments >= 12 for r in refs_t)
    doc = case1()
    doc["beacons"] = [{"id": i + 1, "north_m": 7.0 + 5.0 * i, "east_m": 0.0} for i in range(24)]
    doc["sim"] = {"sensor_max_targets": 4}
    refs, res = run_both(doc, disp, 4, 5)
    assert_same(refs, res)
    assert max(r.segments for r in refs) > 20


@pytest.mark.parametrize(("bend_deg", "failed"), [(20.0, 5), (20.0, 6), (45.0, 6)])
def test_a_failed_beacon_at_a_corner_takes_its_split_in_the_batch_too(bend_deg, failed):
    """A failed beacon at a corner away from the vehicle: the crossing's early share and the
    step after it (``CornerTurn.after_skip``) in the batch as in the scalar core, flight for
    flight; and the flights end where the closed form says."""
    doc = bent_case(bend_deg, guidance={"fov_deg": 70, "initial_heading_deg": 20})
    doc["sim"] = {"failed_beacons": [failed]}
    sc = parse_scenario(doc)
    assert any(p == failed - 1 for c in sc.corner_schedule() for p, _q, _x in c.after_skip)
    disp = Dispersion(bearing_noise_rad=math.radians(0.2), dropout=0.03)
    refs, res = run_both(doc, disp, 4, 7)
    assert_same(refs, res)
    plan = plan_scenario(sc, frozenset({failed}))
    # (flight 4 of seed 7 loses the beacon after the failed one to a dropout at the
    # crossing tick: the core waits a tick for it rather than passing over it too)
    for r in refs:
        assert r.outcome == "completed" and r.segments == 9
        assert r.final_clearance_m == pytest.approx(plan.final_clearance_m, rel=0.03)


@settings(max_examples=20, deadline=None)
@given(n=st.integers(40, 49), bend_deg=st.floats(-6.0, 6.0).filter(lambda b: abs(b) > 0.5),
       every=st.integers(1, 5), seed=st.integers(0, 2**32 - 1))
@example(n=40, bend_deg=-5.393039070286882, every=1, seed=3)     # a tie at an outer corner
def test_the_batch_finds_the_nearest_piece_as_the_scalar_line_does(n, bend_deg, every, seed):
    """On a curve of many pieces the batch tries only each point's grid cell's pieces (or
    every piece, beyond the reach): the clearance and the piece's azimuth are the scalar
    BrokenLine's, near the line and far from it (the piece exactly; the distance to a
    corner within an ulp or two: numpy's hypot is not math's)."""
    model = flight_model(parse_scenario(curved_case(n, bend_deg, every=every)))
    line = _Line(model)
    assert line.grid is not None
    rng = np.random.default_rng(seed)
    (n_lo, e_lo), (n_hi, e_hi) = np.min(model.beacons_ne_m, 0), np.max(model.beacons_ne_m, 0)
    pn = rng.uniform(n_lo - 30.0, n_hi + 30.0, 400)
    pe = rng.uniform(e_lo - 30.0, e_hi + 30.0, 400)
    got, az = line.nearest(pn, pe)
    want = [model.line.nearest(a, b) for a, b in zip(pn, pe, strict=True)]
    np.testing.assert_allclose(got, [w[0] for w in want], rtol=1e-14, atol=0.0)
    np.testing.assert_array_equal(az, [model.line.frames[w[1]].azimuth_rad for w in want])


def test_a_dropout_in_the_first_sample_does_not_start_the_flight_from_beacon_2():
    """A 30 % dropout: about a third of the flights miss beacon 1 in their first sample.
    Every one still flies beacon 1 first (the core waits beacon_timeout_s for it), and so
    every flight flies every beacon: none ends as if beacon 1 had failed."""
    model = flight_model(parse_scenario(case1()))
    disp = Dispersion(dropout=0.3)
    rng = np.random.default_rng(7)
    params = draw_flights(model, disp, rng, 300)
    res = fly_batch(model, disp, params, SampleDraws([rng], [300], model.window, False, True),
                    record=True)
    searched = 0
    for sw in res.switches:                    # (t, from place, to place, ...) per switch
        if sw[0][1] is None:                   # a search first: its acquisition, of place 0
            searched += 1
            assert sw[0][2] == 0
            sw = sw[1:]
        assert [s[1] for s in sw] == [0, 1, 2, 3, 4]
    assert 50 < searched < 150
    assert (res.segments == 5).all()


@pytest.mark.parametrize("shape", [(64, 5, 2001), (3, 1, 1)])
def test_the_sensor_noise_draws_are_standard_normal(shape):
    """SampleDraws' normals (Box-Muller, float32): the shape asked for, finite, mean 0 and
    variance 1, and each tail as heavy as a normal's (the share beyond 1, 2 and 3 sigma),
    the same numbers again from the same seed."""
    from companion.core.flight_model import standard_normals
    z = standard_normals(np.random.default_rng(7), shape)
    assert z.shape == shape and z.dtype == np.float32 and np.isfinite(z).all()
    assert np.array_equal(z, standard_normals(np.random.default_rng(7), shape))
    if z.size < 1000:
        return
    x = z.astype(float).ravel()
    n = x.size                                     # 640,320 draws: tolerances ~5 sigma
    assert abs(x.mean()) < 5.0 / math.sqrt(n)
    assert abs(x.var() - 1.0) < 5.0 * math.sqrt(2.0 / n)
    for k in (1.0, 2.0, 3.0):
        p = math.erfc(k / math.sqrt(2.0))          # P(|z| > k)
        share = float(np.mean(np.abs(x) > k))
        assert abs(share - p) < 5.0 * math.sqrt(p * (1.0 - p) / n)
        assert abs(float(np.mean(x > k)) - p / 2) < 5.0 * math.sqrt(p / 2 / n)  # each side


@pytest.mark.parametrize("case", ["paper_case1", "paper_case4_fov50"])
@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5, 0.75])
def test_the_flight_is_the_closed_form_whatever_the_ticks_phase(case, fraction):
    """Nothing dispersed, the start moved along the first course by a fraction of a tick's
    travel (so the ticks fall elsewhere against each switch): the final clearance is the
    closed form's to 1e-3 m at 50 Hz every time, in the batch and in the scalar loop, but
    for the end itself: the flight ends at the tick where the last look angle is found
    past sigma_max, up to a tick of travel after the closed form's end, on a heading
    alpha_f still off the wall's (case 4: 2.3 deg, up to 1.6 mm nearer or farther). With
    each switch's segment started at its tick, the same flights ended 0 to -13 mm (case 1)
    and -7 to -12 mm (case 4) from the plan, by the phase alone."""
    import yaml

    from tests.helpers import ROOT
    doc = yaml.safe_load((ROOT / "config" / f"{case}.yaml").read_text())
    sc = parse_scenario(doc)
    step = fraction * sc.vehicle.speed_m_s / sc.mavlink.setpoint_rate_hz
    course = sc.frame.wall2ned_angle(sc.guidance.initial_heading_rad)
    doc["vehicle"]["start"]["north_m"] += step * math.cos(course)
    doc["vehicle"]["start"]["east_m"] += step * math.sin(course)
    sc = parse_scenario(doc)
    plan = plan_scenario(sc)
    refs, res = run_both(doc, Dispersion(), 1, 0)
    assert res.outcome[0] == OUTCOMES.index("completed")
    last_tick_m = (sc.vehicle.speed_m_s / sc.mavlink.setpoint_rate_hz
                   * abs(math.sin(math.radians(plan.segments[-1].alpha_f_deg))))
    assert abs(res.final_clearance_m[0] - plan.final_clearance_m) < 1e-3 + last_tick_m
    assert abs(refs[0].final_clearance_m - res.final_clearance_m[0]) < TOL
