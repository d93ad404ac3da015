import pytest

from tests.integration.harness import Procs, children_alive


@pytest.fixture
def procs(tmp_path):
    p = Procs(tmp_path)
    yield p
    pids = [x.popen.pid for x in p.all]
    p.cleanup()
    assert not children_alive(pids), "processes left behind"
