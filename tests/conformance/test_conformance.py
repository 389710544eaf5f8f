"""Differential conformance: every scenario against the stub, in both personalities, held
to what real PX4 SIH and ArduCopter SITL answered (tests/conformance/traces/, recorded by
``python -m tests.conformance.run``). A fact may differ only where
``tests.conformance.compare.DELIBERATE`` says why. With ``PX4_SITL_BIN`` /
``ARDUPILOT_SITL_BIN`` set, the ``sitl`` tests fly each scenario against the real autopilot
too and compare that with the stub, live."""

from __future__ import annotations

import pytest

from tests.conformance.compare import compare
from tests.conformance.run import load_trace, run_scenario
from tests.conformance.scenarios import SCENARIOS
from tests.conformance.targets import RealTarget

PERSONALITIES = ("px4", "ardupilot")


def _unexplained(personality, name, stub, real) -> list[str]:
    return [f"{r.fact}: stub {r.stub!r}, real {r.real!r}"
            for r in compare(personality, name, stub, real) if r.verdict in ("differ",
                                                                              "missing")]


@pytest.mark.parametrize("name", list(SCENARIOS))
@pytest.mark.parametrize("personality", PERSONALITIES)
def test_the_stub_answers_as_the_real_autopilot_did(personality, name, tmp_path):
    real = load_trace(personality).get(name)
    assert real is not None, f"no recording of {personality} {name}: python -m tests.conformance.run"
    assert "error" not in real, real
    stub = run_scenario("stub", personality, name, tmp_path)
    assert not _unexplained(personality, name, stub, real)


@pytest.mark.sitl
@pytest.mark.parametrize("name", list(SCENARIOS))
@pytest.mark.parametrize("personality", PERSONALITIES)
def test_the_stub_answers_as_the_real_autopilot_does(personality, name, tmp_path):
    if not RealTarget.available(personality):
        pytest.skip(f"no {personality} SITL binary")
    real = run_scenario("real", personality, name, tmp_path)
    stub = run_scenario("stub", personality, name, tmp_path)
    assert not _unexplained(personality, name, stub, real)
