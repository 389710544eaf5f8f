"""simulate joins each switch to the stub's ground truth by autopilot time."""

from companion.simulate import _RowAt


def test_a_switch_takes_the_truth_of_its_tick():
    rows = [{"t_s": f"{0.02 * k:.4f}", "k": k} for k in range(1, 6)]
    row_at = _RowAt(rows)
    assert row_at(0.04)["k"] == 2                  # on a tick (written with 4 decimals)
    assert row_at(0.04 - 1e-9)["k"] == 2           # float noise around it
    assert row_at(0.0408)["k"] == 2                # a camera sample answered 0.8 ms later
    assert row_at(0.0599)["k"] == 2                # the next tick not yet
    assert row_at(0.06)["k"] == 3
    assert row_at(0.01) is None                    # before the first tick
    assert row_at(5.0)["k"] == 5
