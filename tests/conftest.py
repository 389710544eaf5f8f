import os

from hypothesis import HealthCheck, settings

# CI (.ci/run) draws the same examples on every run, so a commit's verdict does not depend on
# the luck of the draw; local runs ("dev") draw new ones each time and explore
settings.register_profile("ci", max_examples=40, deadline=None, derandomize=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=15, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "dev"))

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_make_scheduler(config, log):
    """xdist's load scheduling, with the tests of one ``xdist_group`` kept on one worker
    (``tests.helpers.REALTIME``)."""
    from xdist.scheduler import LoadGroupScheduling

    return LoadGroupScheduling(config, log)


@pytest.fixture
def mav_client():
    from tests.mavclient import Client

    c = Client()
    yield c
    c.close()


@pytest.fixture
def stub_factory(mav_client):
    """Start the stub against the client's port; every process is stopped at teardown."""
    from tests.mavclient import StubProcess

    procs = []

    def start(config_path, *extra):
        p = StubProcess(config_path, mav_client.port, *extra)
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.stop()
