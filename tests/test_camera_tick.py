"""With bearings on their own socket the camera drives the tick (runner._tick_time):
answered at once, within a budget of twice the setpoint rate, in real time as in lockstep."""

from types import SimpleNamespace

import pytest

from companion.adapters.link import Attitude
from companion.config import load_scenario
from companion.flight.runner import Companion
from tests.helpers import case1, write_yaml


class _Flight:
    """A companion with a camera on its own socket and a hand-driven wall clock."""

    def __init__(self, tmp_path):
        path = write_yaml(tmp_path, case1(sensor={"source": "udp_json",
                                                  "url": "udp:127.0.0.1:14600"}))
        self.wall_s = 10.0
        self.link = SimpleNamespace(pending=lambda: False, rx_ns=1, sent_setpoints=0,
                                    setpoint=lambda *a: None)
        self.source = SimpleNamespace(separate=True, samples=0, rx_ns=2, sample=self._newest)
        self._sample_t = None
        self.c = Companion(load_scenario(path), self.link, self.source, log=lambda s: None,
                           clock=lambda: self.wall_s)

    def _newest(self, now_s: float, max_age_s: float):
        """The source's sample(): the newest, unless older than max_age_s."""
        if self._sample_t is None or now_s - self._sample_t > max_age_s:
            return None
        return self._sample_t, {1: 0.1}

    def attitude(self, t_s: float, wall_s: float) -> float | None:
        """An ATTITUDE arrives; answer it if the companion would."""
        self.wall_s = wall_s
        self.c.att, self.c._att_wall_s = Attitude(t_s, 0.0, 0.0), wall_s
        return self._answer(self.c._tick_time(True))

    def sample(self, wall_s: float) -> float | None:
        """A camera sample arrives; answer it if the companion would."""
        self.wall_s = wall_s
        self.source.samples += 1
        self._sample_t = self.c._autopilot_now()
        return self._answer(self.c._tick_time(False))

    def _answer(self, t: float | None) -> float | None:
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


def test_a_late_answer_does_not_hold_back_the_next_sample(tmp_path):
    """The computer paused 15 ms before answering a sample; the next one, due 5 ms after
    that answer, still goes out at once."""
    f = _Flight(tmp_path)
    f.attitude(1.000, 10.000)
    assert f.sample(10.001) is not None
    assert f.sample(10.036) is not None         # came at 10.021, read at 10.036
    f.attitude(1.040, 10.040)
    assert f.sample(10.041) is not None


def test_a_camera_faster_than_twice_the_rate_is_thinned(tmp_path):
    """A 200 Hz camera with 50 Hz setpoints: every other sample is answered (100 Hz)."""
    f = _Flight(tmp_path)
    answered = 0
    for k in range(200):                        # one second
        if k % 4 == 0:
            f.attitude(1.0 + 0.005 * k, 10.0 + 0.005 * k)
        answered += f.sample(10.0 + 0.005 * k + 0.001) is not None
    assert 100 <= answered <= 102               # the rate, plus the burst of two


def test_in_lockstep_autopilot_time_paces_the_samples(tmp_path):
    """Lockstep: the wall clock barely moves while autopilot time runs 20 ms a tick."""
    f = _Flight(tmp_path)
    for k in range(5):
        f.attitude(1.0 + 0.02 * k, 10.0 + 1e-4 * k)
        assert f.sample(10.0 + 1e-4 * k + 2e-5) == pytest.approx(1.0 + 0.02 * k, abs=1e-4)


def test_while_the_camera_is_silent_attitude_is_answered_at_the_setpoint_rate(tmp_path):
    """ATTITUDE at 100 Hz, 50 Hz setpoints, a camera at 50 Hz (2 ms after the ATTITUDE)
    that is silent from 1.30 to 1.50 s: the ATTITUDEs are answered before the first sample,
    then left alone while samples come, answered every 20 ms (not every 30 or 40) once the
    last sample (1.282 s) is 1.5 periods old, until the one just before the camera is
    back, and left alone after."""
    f = _Flight(tmp_path)
    answered = []
    for k in range(100):                         # 1 s of ATTITUDE at 100 Hz
        t = 1.0 + 0.01 * k
        if f.attitude(t, 10.0 + 0.01 * k) is not None:
            answered.append(round(t, 3))
        if k % 2 == 0 and not 30 <= k < 50:     # the camera, silent from 1.30 s to 1.50 s
            f.sample(10.0 + 0.01 * k + 0.002)
    assert answered == [1.0, 1.32, 1.34, 1.36, 1.38, 1.40, 1.42, 1.44, 1.46, 1.48, 1.50]


def test_without_attitude_the_camera_alone_gets_no_answer(tmp_path):
    """The ATTITUDE stream stopped (the autopilot is hung, or the link half-broken): camera
    samples more than 0.1 s after the last ATTITUDE are not answered, so PX4's offboard-loss
    failsafe fires instead of the vehicle flying on a stale yaw."""
    f = _Flight(tmp_path)
    f.attitude(1.000, 10.000)
    assert f.sample(10.020) is not None
    assert f.sample(10.090) is not None
    assert [f.sample(10.1 + 0.02 * k) for k in range(1, 20)] == [None] * 19
    f.attitude(1.500, 10.500)                   # back
    assert f.sample(10.505) is not None
