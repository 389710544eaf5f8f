"""simulate joins each switch to the stub's ground truth by autopilot time, in one pass
over the truth file, keeping no more of it than asked."""

from companion.flight.simulate import _scan_truth


def _truth(tmp_path, n: int):
    path = tmp_path / "truth.csv"
    path.write_text("t_s,k\n" + "".join(f"{0.02 * k:.4f},{k}\n" for k in range(1, n + 1)))
    return path


def test_a_switch_takes_the_truth_of_its_tick(tmp_path):
    times = [0.04, 0.04 - 1e-9, 0.0408, 0.0599, 0.06, 0.01, 5.0]     # in any order
    at, last, kept = _scan_truth(_truth(tmp_path, 5), times, 0)
    assert [r and int(r["k"]) for r in at] == [
        2,       # on a tick (written with 4 decimals)
        2,       # float noise around it
        2,       # a camera sample answered 0.8 ms later
        2,       # the next tick not yet
        3,
        None,    # before the first tick
        5]
    assert last["k"] == "5" and kept == []


def test_rows_for_a_plot_are_thinned_evenly(tmp_path):
    _, _, kept = _scan_truth(_truth(tmp_path, 1000), [], 100)
    assert len(kept) == 100 and [int(r["k"]) for r in kept[:3]] == [1, 11, 21]
    _, _, every = _scan_truth(_truth(tmp_path, 50), [], 100)
    assert len(every) == 50


def test_no_truth_file_no_rows(tmp_path):
    assert _scan_truth(tmp_path / "none.csv", [1.0], 10) == ([None], None, [])
