"""Closed-form analysis: the paper's checkpoints, Proposition IV.1, n_min, Algorithm 1, sweeps."""

import math

import numpy as np
import pytest
from hypothesis import assume, example, given
from hypothesis import strategies as st

from companion.core.analysis import (
    ClearanceOutOfRange,
    Layout,
    chain,
    clearance_after_n_min,
    design_initial_heading,
    n_min,
    segments_to_heading_fraction,
)
from tests.layouts import Case, cases

SIGMA70 = math.radians(70)


def paper_layout(n=5, first=7.0) -> Layout:
    return Layout(tuple(range(1, n + 1)), tuple(first + 5.0 * k for k in range(n)), 0.0, 1.0,
                  SIGMA70)


def test_section_v_initial_los():
    assert math.degrees(paper_layout().theta1_rad) == pytest.approx(-8.13, abs=0.005)


def test_case1_five_segments_beta_032():
    c = chain(paper_layout(), math.radians(20))
    assert n_min(c.beta[0], c.beta[1]) == 5
    assert np.all(np.abs(c.beta - 0.32) < 0.01)


def test_fig5_layout_limits():
    lay = paper_layout(40, first=5.0)
    assert math.degrees(lay.theta1_rad) == pytest.approx(-11.31, abs=0.005)
    assert math.degrees(lay.alpha1_max_rad) == pytest.approx(58.69, abs=0.005)
    d, _ = clearance_after_n_min(lay, 0.0, extrapolate=True)
    assert float(d) == pytest.approx(1.0, abs=1e-12)  # d_min = y_u0


@given(cases(max_beacons=8))
def test_proposition_iv1_heading_decreases_to_zero(case):
    """The decay is geometric, but beta_k tends to a limit that can be close to 1: 0.9975
    for sigma_max 35 deg, 2 m gaps and a start 15 m out at 0.3 m, where the heading still
    has 30 % of alpha_1i after 400 segments. 3,000 segments bring every layout of the
    strategy under 1 %; the fast ones underflow long before, so signs and order are checked
    where the heading is still a normal float."""
    c = chain(case.layout(), case.alpha1, n_segments=3000)
    a = c.alpha_f_rad
    live = a > 1e-250 * case.alpha1
    assert live[0] and np.all(a[live] > 0.0)
    # past that the heading is rounding noise of either sign (-5e-324 in segment 313 of
    # sigma_max 83 deg, gaps 2 then 9.375 m, a start 5 m back and 1.28 m out)
    assert np.all(np.abs(a[~live]) <= 1e-250 * case.alpha1)
    assert np.all(np.diff(a[live]) < 0.0)
    assert a[0] < case.alpha1
    assert a[-1] < 1e-2 * case.alpha1
    # beta_k < 1 in every segment, eq. (24) and what follows
    assert np.all(c.beta < 1.0)


def test_proposition_iv1_the_slowest_layout_found():
    """The case hypothesis found, where 200 segments left 1.3 % of alpha_1i."""
    case = Case(first_x_m=9.0, gaps_m=(2.0,), start_y_m=1.0, sigma_max_rad=math.radians(35.0),
                alpha_fraction=0.9375, azimuth_rad=0.0, side=1)
    a200 = chain(case.layout(), case.alpha1, n_segments=200).alpha_f_rad
    a3000 = chain(case.layout(), case.alpha1, n_segments=3000).alpha_f_rad
    assert 1e-2 * case.alpha1 < a200[-1] and a3000[-1] < 1e-2 * case.alpha1


@given(cases(max_beacons=8), st.sampled_from([0.01, 0.05]))
def test_chain_count_solves_eq41_and_brackets_eq42(case, fraction):
    """The chain's own count is the first segment whose end heading is under the fraction
    of alpha_1i. Since alpha_kf = beta_k alpha_ki, eq. 42's beta_2 for every later segment
    can only undercount where the later betas are larger, and only overcount where smaller."""
    lay = case.layout()
    k = segments_to_heading_fraction(lay, case.alpha1, fraction)
    c = chain(lay, case.alpha1, n_segments=max(k, 2))
    a, goal = np.abs(c.alpha_f_rad), fraction * case.alpha1
    assert a[k - 1] < goal and np.all(a[:k - 1] >= goal)
    assert np.allclose(c.alpha_f_rad, c.beta * c.alpha_i_rad, rtol=1e-12, atol=0.0)
    b = c.beta
    nm = n_min(b[0], b[1], fraction)
    if np.all(b[1:] >= b[1]):
        assert k >= nm
    if np.all(b[1:] <= b[1]):
        assert k <= nm


def test_chain_count_stops_where_the_chain_breaks_down():
    """Three beacons 0.5 m apart, a 2 deg field of view, a start 15 m back and 5 m out, so
    alpha_1i = -17.4 deg (toward the wall, B1 1 deg inside the view): segment 4, on the
    first beacon past the layout, starts with it at a look angle of -1.7 deg, out of view,
    and the chain goes non-finite, with |alpha| still over 90 % of alpha_1i. The count
    says None, without numpy warnings. (It also stops there instead of running
    100,000 segments of NaN: a speed, not checked here.)"""
    import warnings

    lay = Layout((1, 2, 3), (0.0, 0.5, 1.0), -15.0, 5.0, math.radians(2.0))
    alpha1 = math.radians(-17.4)
    assert 0.0 < alpha1 - lay.theta1_rad < lay.sigma_max_rad          # a valid start (eq. 1)
    with np.errstate(invalid="ignore"):
        a = chain(lay, alpha1, n_segments=8).alpha_f_rad
    assert np.all(np.isfinite(a[:4])) and not np.any(np.isfinite(a[4:]))
    assert np.all(np.abs(a[:4]) > 0.9 * abs(alpha1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert segments_to_heading_fraction(lay, alpha1) is None


def test_chain_count_against_eq42_in_the_paper_layout_and_a_slow_one():
    """Section V (case 1): both give 5. The slowest layout found above: beta grows from
    0.98 toward 1 and eq. 42 falls short of the chain by a third."""
    assert segments_to_heading_fraction(paper_layout(), math.radians(20)) == 5
    slow = Case(first_x_m=9.0, gaps_m=(2.0,), start_y_m=1.0, sigma_max_rad=math.radians(35.0),
                alpha_fraction=0.9375, azimuth_rad=0.0, side=1)
    c = chain(slow.layout(), slow.alpha1)
    nm = n_min(c.beta[0], c.beta[1])
    k = segments_to_heading_fraction(slow.layout(), slow.alpha1)
    assert k > 1.3 * nm
    assert segments_to_heading_fraction(slow.layout(), slow.alpha1, max_segments=k - 1) is None
    assert segments_to_heading_fraction(slow.layout(), 0.0) == 1


@given(cases())
def test_closed_form_internal_consistency(case):
    # eq. 11 at each end and eq. 5 with sin(sigma_max); the chain's end point lies at
    # clearance R_f sin(-theta_f) and the next segment starts there.
    c = chain(case.layout(), case.alpha1)
    assert np.allclose(c.alpha_f_rad - c.theta_f_rad, case.sigma_max_rad)
    assert np.allclose(c.alpha_i_rad[1:], c.alpha_f_rad[:-1])                  # eq. 19
    xs = np.array(case.xs)
    ranges_next = np.hypot(xs[1:] - c.x_f_m[:-1], c.clearance_m[:-1])          # eq. 8
    assert np.allclose(c.range_i_m[1:], ranges_next)
    # eq. 9: the gain would bring alpha to 0 when theta reaches -pi/2
    assert np.allclose(c.alpha_i_rad + c.gain * (-math.pi / 2 - c.theta_i_rad), 0.0)


def test_n_min_eq42():
    assert n_min(0.5, 0.5) == math.ceil(1 + math.log(0.02) / math.log(0.5))
    assert n_min(0.005, 0.3) == 1  # already below the fraction after one segment
    assert n_min(0.3, 0.3, final_heading_fraction=0.1) == math.ceil(
        1 + math.log(0.1 / 0.3) / math.log(0.3))


@given(cases())
def test_sweep_is_vectorised_scalar(case):
    lay = case.layout()
    grid = np.linspace(0.0, lay.alpha1_max_rad * 0.99, 7)
    d, n = clearance_after_n_min(lay, grid)
    for a, dv, nv in zip(grid, d, n, strict=True):
        ds, ns = clearance_after_n_min(lay, float(a))
        assert float(ds) == pytest.approx(float(dv), rel=1e-12)
        assert int(ns) == int(nv)


def test_sigma_sweep_matches_per_value_chain():
    lay = paper_layout()
    sig = np.radians([50.0, 60.0, 70.0, 80.0])
    d, _ = clearance_after_n_min(lay, math.radians(20), sig)
    for s, dv in zip(sig, d, strict=True):
        ref = Layout(lay.beacon_ids, lay.beacon_x_m, 0.0, 1.0, float(s))
        assert float(clearance_after_n_min(ref, math.radians(20))[0]) == pytest.approx(dv)


def test_clearance_grows_with_alpha1():
    lay = paper_layout(7)
    grid = np.linspace(0.0, lay.alpha1_max_rad, 3000)
    d, _ = clearance_after_n_min(lay, grid)
    assert d[0] == pytest.approx(1.0)
    assert np.all(np.diff(d) >= -1e-12)


@pytest.mark.parametrize("desired", [4.0, 5.0, 7.0])
def test_algorithm1_case2(desired):
    lay = paper_layout(7)
    des = design_initial_heading(lay, desired)
    assert des.achieved_clearance_m == pytest.approx(desired, abs=1e-6)
    c = chain(lay, des.alpha1_rad)
    assert float(c.clearance_m[des.n_min - 1]) == pytest.approx(desired, abs=1e-6)
    assert 0.0 < des.alpha1_rad < lay.alpha1_max_rad


@given(st.floats(0.0, 1.0), cases())
def test_algorithm1_inverts_the_sweep(u, case):
    lay = case.layout()
    grid = np.linspace(0.0, lay.alpha1_max_rad, 4097)
    d, _ = clearance_after_n_min(lay, grid)
    target = float(d[0] + (0.02 + 0.96 * u) * (d[-1] - d[0]))
    try:
        des = design_initial_heading(lay, target)
    except ClearanceOutOfRange as exc:
        # only allowed when the target falls in a jump where n_min changes
        assert "gap" in str(exc)
        return
    assert des.achieved_clearance_m == pytest.approx(target, abs=1e-6)


def test_algorithm1_out_of_range():
    lay = paper_layout(5)
    with pytest.raises(ClearanceOutOfRange) as err:
        design_initial_heading(lay, 0.5)
    assert err.value.d_min_m == pytest.approx(1.0)
    with pytest.raises(ClearanceOutOfRange):
        design_initial_heading(lay, 100.0)


@given(fov_deg=st.floats(35.0, 85.0), y0_m=st.floats(0.2, 6.0), spacing_m=st.floats(2.0, 12.0),
       alpha_share=st.floats(0.05, 0.95), tol_rad=st.sampled_from([1e-4, 1e-5, 1e-6]))
# found by a fresh-clone CI run: 2.1e-7 m off at 1e-4 rad, over the 2e-3 * tol it was held to
@example(fov_deg=35.0, y0_m=0.5, spacing_m=4.0, alpha_share=0.9375, tol_rad=1e-4)
def test_the_converged_clearances_tail_is_the_rest_of_the_chain(fov_deg, y0_m, spacing_m,
                                                               alpha_share, tol_rad):
    """With ``tail`` the chain stops at a loose heading and adds the geometric rest of the
    clearance: it lands where the chain run to 1e-13 rad lands, the closer the tighter the
    tolerance (without the tail, 1e-4 rad leaves ~1e-4 m), and from many starts at once
    (``start_m``) as from each alone."""
    from companion.core.analysis import converged_clearance_m
    sm = math.radians(fov_deg)
    lay = Layout(tuple(range(5)), tuple(7.0 + spacing_m * k for k in range(5)), 0.0, y0_m, sm)
    # a heading that keeps the first beacon in view (eq. 1)
    alpha = lay.theta1_rad + alpha_share * sm
    ref = float(converged_clearance_m(lay, alpha, spacing_m, 1e-13, max_segments=5000))
    assume(math.isfinite(ref))
    got = float(converged_clearance_m(lay, alpha, spacing_m, tol_rad, tail=True))
    assert got == pytest.approx(ref, abs=5e-3 * tol_rad + 1e-11)
    # from several starts at once, each row as its own layout gives it
    xs, ys = np.array([0.0, -1.0, 0.5]), np.array([y0_m, y0_m * 1.1, y0_m * 0.9])
    many = converged_clearance_m(lay, np.full(3, alpha), spacing_m, tol_rad,
                                 start_m=(xs, ys), tail=True)
    for x0, y0, m in zip(xs, ys, many, strict=True):
        one = Layout(lay.beacon_ids, lay.beacon_x_m, float(x0), float(y0), sm)
        alone = converged_clearance_m(one, np.array([alpha]), spacing_m, tol_rad, tail=True)[0]
        # every row runs until the slowest converges: the same to the tail's accuracy
        assert m == pytest.approx(alone, abs=5e-3 * tol_rad + 1e-11, nan_ok=True)
