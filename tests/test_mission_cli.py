"""`companion mission` (companion.mission_client): what an update becomes, argument errors, and the
retry/timeout path over real UDP.  (Against the real daemon: the end-to-end test of issue 11.)"""

from __future__ import annotations

import asyncio
import math
import socket

import pytest

from companion import cli
from companion import mission_client as mc
from companion.link.codec import (
    GCS_SYSID, MAV_CMD_DO_FOLLOW, MAV_CMD_DO_ORBIT, MAV_COMP_ID_MISSIONPLANNER, MAV_PARAM_TYPE_REAL32, Codec, Command,
    LatLon, M, NorthEast, ParamRequestList, ParamRequestRead, ParamSet,
)

COMP = 191


# -- what an update becomes (pure) ------------------------------------------------------


def test_radius_or_rate_alone_is_a_param_set():
    assert mc.plan(mc.MissionUpdate(radius_m=5.0)) == [mc.SetParam("ENC_RADIUS", 5.0)]
    assert mc.plan(mc.MissionUpdate(rate_rad_s=-0.2)) == [mc.SetParam("ENC_RATE", -0.2)]
    assert mc.MissionUpdate(radius_m=5.0).reads_needed() == ()


def test_follow_goes_first_and_alone_it_is_a_do_follow():
    assert mc.plan(mc.MissionUpdate(follow_sysid=200)) == [mc.Follow(200)]
    follow, orbit = mc.plan(mc.MissionUpdate(NorthEast(1, 2), rate_rad_s=0.5, radius_m=2.0, follow_sysid=0))
    assert (follow, orbit) == (mc.Follow(0), mc.Orbit(2.0, 1.0, NorthEast(1, 2)))


def test_a_target_alone_keeps_radius_and_rate():
    (orbit,) = mc.plan(mc.MissionUpdate(LatLon(47.4, 8.5)))
    assert orbit.centre == LatLon(47.4, 8.5) and math.isnan(orbit.radius_m) and math.isnan(orbit.speed_m_s)
    assert mc.MissionUpdate(LatLon(47.4, 8.5)).reads_needed() == ()


def test_radius_and_rate_together_are_one_orbit_signed_by_the_rate():
    assert mc.plan(mc.MissionUpdate(radius_m=4.0, rate_rad_s=-0.25)) == [mc.Orbit(-4.0, 1.0, None)]
    assert mc.plan(mc.MissionUpdate(radius_m=4.0, rate_rad_s=0.25)) == [mc.Orbit(4.0, 1.0, None)]
    assert mc.plan(mc.MissionUpdate(radius_m=4.0, rate_rad_s=0.0)) == [mc.Orbit(4.0, 0.0, None)]


def test_a_target_with_one_of_radius_and_rate_reads_the_other_to_keep_it():
    with_rate = mc.MissionUpdate(NorthEast(3, 4), rate_rad_s=-0.1)
    assert with_rate.reads_needed() == ("ENC_RADIUS",)
    assert mc.plan(with_rate, {"ENC_RADIUS": 5.0}) == [mc.Orbit(-5.0, pytest.approx(0.5), NorthEast(3, 4))]
    with_radius = mc.MissionUpdate(NorthEast(3, 4), radius_m=2.0)
    assert with_radius.reads_needed() == ("ENC_RATE",)
    assert mc.plan(with_radius, {"ENC_RATE": -0.3}) == [mc.Orbit(-2.0, pytest.approx(0.6), NorthEast(3, 4))]  # direction kept


@pytest.mark.parametrize("kw", [
    dict(), dict(radius_m=0.0), dict(radius_m=math.nan), dict(rate_rad_s=math.inf), dict(follow_sysid=256),
    dict(follow_sysid=3, target=NorthEast(0, 0)), dict(target=LatLon(91, 0)), dict(target=NorthEast(3e5, 0)),
])
def test_a_bad_update_is_refused_before_anything_is_sent(kw):
    with pytest.raises(ValueError):
        mc.MissionUpdate(**kw)


def test_exit_codes_and_lines():
    ok = mc.Outcome("ENC_RADIUS = 5", "accepted")
    no = mc.Outcome("DO_FOLLOW 3", "refused", "DENIED", ("follow: sysid 3 unheard",))
    silent = mc.Outcome("x", "no_answer", "nothing")
    assert mc.UpdateResult((ok,)).exit_code == 0
    assert mc.UpdateResult((ok, no)).exit_code == 1
    assert mc.UpdateResult((no, silent)).exit_code == 2
    assert no.line() == 'DO_FOLLOW 3: refused (DENIED): "follow: sysid 3 unheard"'
    assert mc.Orbit(-5.0, 0.5, LatLon(47.4, 8.5)).describe() == "DO_ORBIT centre 47.4000000, 8.5000000 radius 5 m counter-clockwise at 0.5 m/s"


# -- argument errors --------------------------------------------------------------------


@pytest.mark.parametrize("argv, message", [
    (["--radius", "3"], "the following arguments are required: --url"),
    (["--url", "udpout:127.0.0.1:9", "--target", "95,0"], "latitude in [-90, 90]"),
    (["--url", "udpout:127.0.0.1:9", "--target", "47.4"], "LAT,LON"),
    (["--url", "udpout:127.0.0.1:9", "--target", "1,2", "--target-ned", "3,4"], "not allowed with argument --target"),
    (["--url", "udpout:127.0.0.1:9", "--target-ned", "3,x"], "NORTH,EAST"),
    (["--url", "udpout:127.0.0.1:9", "--radius", "-1"], "--radius: expected a number > 0"),
    (["--url", "udpout:127.0.0.1:9", "--radius", "inf"], "--radius: expected a finite number"),
    (["--url", "udpout:127.0.0.1:9", "--rate", "nan"], "--rate: expected a finite number"),
    (["--url", "udpout:127.0.0.1:9", "--follow", "256"], "--follow: expected an integer 0-255"),
    (["--url", "udpout:127.0.0.1:9", "--sysid", "0", "--radius", "2"], "--sysid: expected an integer 1-255"),
    (["--url", "udpout:127.0.0.1:9", "--radius", "2", "--timeout", "0"], "--timeout: expected a number > 0"),
])
def test_argument_errors_are_argparse_messages(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["mission", *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.parametrize("argv, message", [
    (["--url", "udpout:127.0.0.1:9"], "nothing to do"),
    (["--url", "udpout:127.0.0.1:9", "--follow", "3", "--target", "47.4,8.5"], "contradict"),
    (["--url", "nowhere:1", "--radius", "2"], "unknown link type"),
    (["--url", "udpout:127.0.0.1:9", "--radius", "2", "--key", "/nonexistent/team.key"], "--key: /nonexistent/team.key: key file not found"),
])
def test_usage_errors_are_one_line(argv, message, capsys):
    assert cli.main(["mission", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_key_readable_by_others_is_refused(tmp_path, capsys):
    key = tmp_path / "team.key"
    key.write_bytes(bytes(32))
    key.chmod(0o644)
    assert cli.main(["mission", "--url", "udpout:127.0.0.1:9", "--radius", "2", "--key", str(key)]) == 2
    assert "accessible by group or others" in capsys.readouterr().err


# -- retries and time-outs over real UDP ------------------------------------------------


def received(sock: socket.socket, key: bytes | None = None) -> list:
    """Everything that arrived on ``sock`` (the sender has returned: nothing more is coming), decoded."""
    rx = Codec(1, COMP, key)
    out = []
    sock.setblocking(False)
    while True:
        try:
            data = sock.recv(65536)
        except BlockingIOError:
            return out
        out += rx.decode(data)


@pytest.fixture
def silent_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        yield s


def test_nothing_answers_exit_2_after_every_attempt_and_the_rest_not_sent(silent_port, capsys, tmp_path):
    key = tmp_path / "k"
    key.write_bytes(bytes(range(32)))
    key.chmod(0o600)
    port = silent_port.getsockname()[1]
    code = cli.main(["mission", "--url", f"udpout:127.0.0.1:{port}", "--sysid", "3", "--follow", "7", "--radius", "4",
                     "--timeout", "0.3", "--key", str(key)])
    out = capsys.readouterr().out.splitlines()
    assert code == 2
    assert out[0].startswith("DO_FOLLOW 7: no answer") and out[1].startswith("ENC_RADIUS = 4: not sent")
    frames = received(silent_port, bytes(range(32)))  # signed with the key: a keyed receiver takes them
    assert [(type(f), f.command, f.target_system, f.target_component, f.confirmation) for f in frames] == \
        [(Command, MAV_CMD_DO_FOLLOW, 3, COMP, attempt) for attempt in range(mc.DEFAULT_ATTEMPTS)]
    assert all((f.sysid, f.compid) == (GCS_SYSID, MAV_COMP_ID_MISSIONPLANNER) for f in frames)


def test_show_with_nothing_answering_exits_2(silent_port, capsys):
    port = silent_port.getsockname()[1]
    assert cli.main(["mission", "--url", f"udpout:127.0.0.1:{port}", "--show", "--timeout", "0.3"]) == 2
    assert "parameters: no answer" in capsys.readouterr().out
    assert [type(m).__name__ for m in received(silent_port)] == ["ParamRequestList"] * mc.DEFAULT_ATTEMPTS


class Responder(asyncio.DatagramProtocol):
    """A hand-played companion 1/191 on real UDP for the retry paths: records every request, ``answer`` replies."""

    def __init__(self) -> None:
        self.codec = Codec(1, COMP)
        self.requests: list = []

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data, addr) -> None:
        for m in self.codec.decode(data):
            self.requests.append(m)
            for frame in self.answer(m):
                self.transport.sendto(frame, addr)

    def answer(self, m) -> list[bytes]:
        raise NotImplementedError

    @classmethod
    def serving(cls, client):
        """Run ``client(url)`` (a coroutine function) against one; (its result, the requests heard)."""
        async def run():
            transport, responder = await asyncio.get_running_loop().create_datagram_endpoint(cls, local_addr=("127.0.0.1", 0))
            try:
                return await client(f"udpout:127.0.0.1:{transport.get_extra_info('sockname')[1]}"), responder.requests
            finally:
                transport.close()

        return asyncio.run(run())


class SecondTimeLucky(Responder):
    """Answers a request only when it comes the second time (the first answer "lost")."""

    def answer(self, m) -> list[bytes]:
        if len(self.requests) != 2:
            return []
        if isinstance(m, ParamSet):
            return [self.codec.param_value(m.param_id, m.value, m.param_type, 4, 0)]
        return [self.codec.command_ack(m.command, M.MAV_RESULT_ACCEPTED, GCS_SYSID, 190, result_param2=9)]


@pytest.mark.parametrize("update, first", [
    (mc.MissionUpdate(radius_m=6.5), ParamSet(GCS_SYSID, 190, 1, COMP, "ENC_RADIUS", 6.5, MAV_PARAM_TYPE_REAL32)),
    (mc.MissionUpdate(NorthEast(12.5, -3.0), radius_m=3.0, rate_rad_s=0.2), MAV_CMD_DO_ORBIT),
])
def test_a_lost_answer_is_asked_again(update, first):
    result, requests = SecondTimeLucky.serving(
        lambda url: mc.send_update(url, update, timeout_s=7.5, attempts=30))  # asked every 0.25 s
    assert [o.status for o in result.outcomes] == ["accepted"] and result.exit_code == 0
    assert len(requests) >= 2 and type(requests[0]) is type(requests[1])  # (a third if the answer was slow)
    if isinstance(first, ParamSet):
        assert requests[0] == first
    else:
        cmd = requests[0]
        assert (cmd.command, cmd.frame, cmd.x, cmd.y, cmd.params[:2]) == (first, M.MAV_FRAME_LOCAL_NED, 125000, -30000, (3.0, pytest.approx(0.6)))
        assert cmd.location() == NorthEast(12.5, -3.0)
        assert result.outcomes[0].mission_seq == 9


@pytest.mark.parametrize("argv, check", [
    (["--target", "-33.9,-151.2", "--radius", "3", "--rate", "-0.1"],  # a southern, western target: argparse must not take it for an option
     lambda c: (c.command, c.frame, c.x, c.y, c.params[0], c.params[1]) == (MAV_CMD_DO_ORBIT, M.MAV_FRAME_GLOBAL, -339000000, -1512000000,
                                                                          -3.0, pytest.approx(0.3))),
    (["--target-ned", "-4.5,0.25"],
     lambda c: (c.frame, c.x, c.y) == (M.MAV_FRAME_LOCAL_NED, -45000, 2500) and math.isnan(c.params[0]) and math.isnan(c.params[1])),
    (["--radius", "3", "--rate", "0.5"], lambda c: (c.frame, c.x, c.y, c.params[:2]) == (M.MAV_FRAME_GLOBAL, 2**31 - 1, 2**31 - 1, (3.0, 1.5))),
    (["--rate", "-1e-3"], lambda c: (c.param_id, c.value, c.param_type) == ("ENC_RATE", pytest.approx(-1e-3), MAV_PARAM_TYPE_REAL32)),
    (["--follow", "0"], lambda c: (c.command, c.params[0], c.frame) == (MAV_CMD_DO_FOLLOW, 0.0, None)),
])
def test_what_the_cli_sends(argv, check, silent_port):
    port = silent_port.getsockname()[1]
    assert cli.main(["mission", "--url", f"udpout:127.0.0.1:{port}", "--timeout", "0.1", *argv]) == 2
    frames = received(silent_port)
    assert len(frames) == mc.DEFAULT_ATTEMPTS and check(frames[0])


class LosesOneValue(Responder):
    """Answers PARAM_REQUEST_LIST with every parameter but ENC_FOLLOW (index 2, "lost"), and a read by index."""

    VALUES = (("ENC_RADIUS", 2.5, MAV_PARAM_TYPE_REAL32), ("ENC_RATE", -0.15, MAV_PARAM_TYPE_REAL32),
              ("ENC_FOLLOW", 200, M.MAV_PARAM_TYPE_INT32), ("ENC_MIS_SEQ", 16777215, M.MAV_PARAM_TYPE_INT32))

    def answer(self, m) -> list[bytes]:
        wanted = [0, 1, 3] if isinstance(m, ParamRequestList) else [m.param_index] if isinstance(m, ParamRequestRead) else []
        return [self.codec.param_value(*self.VALUES[i], len(self.VALUES), i) for i in wanted]


def test_show_asks_again_for_a_lost_parameter_by_index(capsys):
    code, requests = LosesOneValue.serving(
        lambda url: asyncio.to_thread(cli.main, ["mission", "--url", url, "--show", "--timeout", "4.5"]))
    assert code == 0
    assert capsys.readouterr().out.splitlines() == ["ENC_RADIUS = 2.5", "ENC_RATE = -0.15", "ENC_FOLLOW = 200", "ENC_MIS_SEQ = 16777215"]
    assert [type(r).__name__ for r in requests[:2]] == ["ParamRequestList", "ParamRequestRead"] and requests[1].param_index == 2
