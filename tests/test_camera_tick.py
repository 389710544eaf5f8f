"""With bearings on their own socket the camera drives the tick (runner._tick_time):
answered at once, at most twice the setpoint rate, in real time as in lockstep."""

from types import SimpleNamespace

import pytest

from companion.config import load_scenario
from companion.link import Attitude
from companion.runner import Companion
from tests.helpers import case1, write_yaml


class _Flight:
    """A companion with a camera on its own socket and a hand-driven wall clock."""

    def __init__(self, tmp_path):
        path = write_yaml(tmp_path, case1(sensor={"source": "udp_json",
                                                  "url": "udp:127.0.0.1:14600"}))
        self.wall_s = 10.0
        self.link = SimpleNamespace(pending=lambda: False, rx_ns=1, sent_setpoints=0,
                                    setpoint=lambda *a: None)
        self.source = SimpleNamespace(separate=True, samples=0, rx_ns=2)
        self.c = Companion(load_scenario(path), self.link, self.source, log=lambda s: None,
                           clock=lambda: self.wall_s)

    def attitude(self, t_s: float, wall_s: float) -> None:
        self.wall_s = wall_s
        self.c.att, self.c._att_wall_s = Attitude(t_s, 0.0, 0.0), wall_s

    def sample(self, wall_s: float) -> float | None:
        """A camera sample arrives; answer it if the companion would."""
        self.wall_s = wall_s
        self.source.samples += 1
        t = self.c._tick_time(False)
        if t is not None:
            self.c._send(t, (0.0, 0.0), -2.0, 0.0)
        return t


def test_a_sample_after_a_late_attitude_is_answered_at_once(tmp_path):
    """The ATTITUDE before it came 14 ms late: the extrapolated autopilot time says only
    6 ms passed since the last answer, the wall clock says 20 ms: not too soon."""
    f = _Flight(tmp_path)
    f.attitude(1.000, 10.000)
    assert f.sample(10.015) == pytest.approx(1.015)
    f.attitude(1.020, 10.034)                  # due at 10.020
    assert f.sample(10.035) == pytest.approx(1.021)


def test_samples_closer_than_half_a_period_wait(tmp_path):
    f = _Flight(tmp_path)
    f.attitude(1.000, 10.000)
    assert f.sample(10.002) is not None
    assert f.sample(10.007) is None            # 5 ms later, at 50 Hz: too soon
    f.attitude(1.020, 10.020)
    assert f.sample(10.021) == pytest.approx(1.021)


def test_in_lockstep_autopilot_time_paces_the_samples(tmp_path):
    """Lockstep: the wall clock barely moves while autopilot time runs 20 ms a tick."""
    f = _Flight(tmp_path)
    for k in range(5):
        f.attitude(1.0 + 0.02 * k, 10.0 + 1e-4 * k)
        assert f.sample(10.0 + 1e-4 * k + 2e-5) == pytest.approx(1.0 + 0.02 * k, abs=1e-4)
