import pytest

from tests.integration.harness import Procs, children_alive, processes_mentioning


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    pids = [x.popen.pid for x in p.all]
    p.cleanup()  # what the test left running is killed here, and reaped
    assert not children_alive(pids)
    # Grandchildren (a swarm's vehicles and daemons) name files under tmp_path in their
    # command lines; none may outlive the test.
    assert not processes_mentioning(str(tmp_path)), "processes left behind"
