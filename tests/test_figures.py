"""`figures` (issue 11, part 5): the paper's figures regenerate, and the numbers they are
drawn from are the committed ones and the paper's (the pixels are not compared)."""

from __future__ import annotations

import json

import pytest

from companion.commands.figures import draw_figures
from tests.helpers import ROOT

COMMITTED = ROOT / "docs" / "figures"


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    return out, draw_figures(out)


def _close(a, b, path="") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{path}[{k}]")
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-9), path
    else:
        assert a == b, path


def test_the_committed_figures_are_what_the_code_draws(drawn):
    out, numbers = drawn
    for name in ("fig5", "case1", "case2", "case3", "case4", "fig10d"):
        assert (out / f"{name}.png").stat().st_size > 10_000
        assert (COMMITTED / f"{name}.png").exists()
    _close(numbers, json.loads((COMMITTED / "numbers.json").read_text()))


def test_the_numbers_are_the_papers(drawn):
    _out, n = drawn
    f5 = n["fig5"]
    assert f5["theta1_deg"] == pytest.approx(-11.31, abs=0.005)        # Section IV
    assert f5["alpha1_max_deg"] == pytest.approx(58.69, abs=0.005)
    assert f5["d_min_m"] == pytest.approx(1.0, abs=1e-12)
    assert 13.2 < f5["d_max_m"] < 13.8          # the paper: 13.23 (text), 13.54 (Fig. 5)
    case1 = n["case1"]["case1"]
    assert case1["n_min"] == 5 and case1["segments"] == 5
    assert case1["simulated_final_clearance_m"] == pytest.approx(
        case1["plan_final_clearance_m"], abs=1e-3)
    for key in ("case2", "case3", "case4"):
        for name, v in n[key].items():
            assert v["simulated_final_clearance_m"] == pytest.approx(
                v["plan_final_clearance_m"], abs=1e-2), name
    # Case 2: Algorithm 1 gives the desired clearances (4, 5, 7 m) in closed form
    for name, want in (("case2_d4", 4.0), ("case2_d5", 5.0), ("case2_d7", 7.0)):
        assert n["case2"][name]["plan_final_clearance_m"] == pytest.approx(want, abs=0.02)
    # Case 3: beacon 3 failed, flown from beacon 2 straight to 4: four segments
    assert n["case3"]["case3"]["switch_from"] == [1, 2, 4, 5]
    # Case 4: the wider the field of view, the nearer the wall (Fig. 10c-d)
    finals = [n["case4"][f"case4_fov{f}"]["simulated_final_clearance_m"] for f in (50, 60, 70, 80)]
    assert finals == sorted(finals, reverse=True)
