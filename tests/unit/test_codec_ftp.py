"""MAVLink FTP (companion.link.messages.ftp) and the daemon's answer to it, without sockets: a request
to this component gets the NAK of a component with no files; foreign, broadcast, reply and malformed
FILE_TRANSFER_PROTOCOL frames get nothing and are counted."""

from __future__ import annotations

import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from companion.clock import FakeClock
from companion.daemon import Daemon
from companion.link import codec
from companion.link.codec import M, Codec, FtpMessage
from companion.operator import FTP_ANSWER
from tests.bench import CFG

MAVPROXY = (255, 230)  # MAVProxy's source system/component
PARAM_FILE = b"@PARAM/param.pck?withdefaults=1"


def _open_ro(target_system: int = 1, target_component: int = 191, seq: int = 0, session: int = 223) -> bytes:
    """MAVProxy's first FTP request: OpenFileRO of the parameter file."""
    return Codec(*MAVPROXY).ftp(target_system, target_component, seq, codec.FTP_OP_OPEN_FILE_RO, PARAM_FILE, session=session)


def _header(frame: bytes) -> tuple:
    """A FILE_TRANSFER_PROTOCOL frame read as MAVProxy reads it (pymavlink, then mavproxy_ftp.op_parse's struct)."""
    (m,) = M.MAVLink(None).parse_buffer(frame)
    hdr = struct.unpack("<HBBBBBBI", bytes(m.payload[:12]))
    return (m.target_system, m.target_component, *hdr, bytes(m.payload[12:12 + hdr[3]]))


def test_a_request_is_decoded_with_its_header_and_the_bytes_it_uses():
    (req,) = Codec(1, 191).decode(_open_ro(seq=41, session=7))
    assert req == FtpMessage(*MAVPROXY, 0, 1, 191, 41, 7, codec.FTP_OP_OPEN_FILE_RO, 0, 0, 0, PARAM_FILE)
    assert req.is_request


def test_the_nak_answers_the_request_as_the_mavlink_ftp_service_says():
    (req,) = Codec(1, 191).decode(_open_ro(seq=41, session=7))
    nak = Codec(1, 191).ftp_nak(req, codec.FTP_ERR_UNKNOWN_COMMAND)
    # to its sender; seq_number + 1, its session, opcode NAK, size 1, req_opcode the request's, data[0] the error
    assert _header(nak) == (*MAVPROXY, 42, 7, codec.FTP_NAK, 1, codec.FTP_OP_OPEN_FILE_RO, 0, 0, 0, bytes([7]))
    (back,) = Codec(*MAVPROXY).decode(nak)
    assert (back.sysid, back.compid, back.opcode, back.req_opcode, back.data) == (1, 191, codec.FTP_NAK, codec.FTP_OP_OPEN_FILE_RO, b"\x07")
    assert not back.is_request


def test_a_fail_errno_nak_carries_its_errno_and_the_sequence_number_wraps():
    req = FtpMessage(*MAVPROXY, 0, 1, 191, 0xFFFF, 3, codec.FTP_OP_CREATE_FILE, 0, 0, 0, b"x")
    nak = Codec(1, 191).ftp_nak(req, codec.FTP_ERR_FAIL_ERRNO, 13)
    assert _header(nak)[2:6] == (0, 3, codec.FTP_NAK, 2) and _header(nak)[-1] == bytes([codec.FTP_ERR_FAIL_ERRNO, 13])
    for error, errno in ((codec.FTP_ERR_FAIL_ERRNO, None), (codec.FTP_ERR_FILE_NOT_FOUND, 2)):
        try:
            Codec(1, 191).ftp_nak(req, error, errno)
        except ValueError:
            continue
        raise AssertionError(f"error {error} with errno {errno} accepted")


def _raw_ftp(payload: bytes, target=(1, 191)) -> bytes:
    """A FILE_TRANSFER_PROTOCOL with any payload bytes (the codec's encoder refuses what this makes)."""
    mav = M.MAVLink(None, srcSystem=MAVPROXY[0], srcComponent=MAVPROXY[1])
    return mav.file_transfer_protocol_encode(0, *target, payload.ljust(251, b"\0")).pack(mav)


def test_a_payload_claiming_more_data_than_it_holds_is_dropped_and_counted():
    cd = Codec(1, 191)
    assert cd.decode(_raw_ftp(struct.pack("<HBBBBBBI", 0, 0, codec.FTP_OP_OPEN_FILE_RO, 240, 0, 0, 0, 0))) == []
    assert cd.rx_errors == {"ftp_malformed": 1}


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=251))
def test_any_payload_is_a_message_or_a_counted_drop(payload):
    cd = Codec(1, 191)
    out = cd.decode(_raw_ftp(payload))
    assert (len(out) == 1 and isinstance(out[0], FtpMessage) and len(out[0].data) <= codec.FTP_DATA_LEN) or \
        (out == [] and cd.rx_errors == {"ftp_malformed": 1})


class _Link:
    """The daemon's link API, recording what is sent."""

    def __init__(self) -> None:
        self.sent: list[bytes] = []
        self.connected = True

    def send(self, data: bytes) -> bool:
        self.sent.append(data)
        return True


def _daemon() -> tuple[Daemon, _Link, _Link]:
    d = Daemon(1, CFG, clock=FakeClock())
    vehicle, gcs = _Link(), _Link()
    d.link, d.gcs.link = vehicle, gcs  # type: ignore[assignment]
    return d, vehicle, gcs


def _ftp_replies(frames: list[bytes]) -> list[FtpMessage]:
    rx = Codec(*MAVPROXY)
    return [m for f in frames for m in rx.decode(f) if isinstance(m, FtpMessage)]


def test_the_daemon_naks_every_request_to_its_component_on_the_link_it_came_by():
    d, vehicle, gcs = _daemon()
    for seq, opcode in enumerate((codec.FTP_OP_OPEN_FILE_RO, codec.FTP_OP_LIST_DIRECTORY, codec.FTP_OP_TERMINATE_SESSION,
                                  codec.FTP_OP_RESET_SESSIONS, codec.FTP_OP_NONE, 16)):
        d.gcs.on_data(Codec(*MAVPROXY).ftp(1, 191, 2 * seq, opcode, session=5), False)
    naks = _ftp_replies(gcs.sent)
    assert [(n.opcode, n.req_opcode, n.seq, n.session, n.data) for n in naks] == [
        (codec.FTP_NAK, op, 2 * k + 1, 5, bytes([FTP_ANSWER])) for k, op in enumerate((4, 3, 1, 2, 0, 16))]
    assert FTP_ANSWER == codec.FTP_ERR_UNKNOWN_COMMAND
    d.gcs.on_data(_open_ro(seq=0), False)  # sent again (its NAK lost): the same answer
    assert _ftp_replies(gcs.sent[-1:])[0].seq == 1
    d._on_vehicle_data(_open_ro(seq=9), False)  # routed by the autopilot: answered on the vehicle link
    assert [n.seq for n in _ftp_replies(vehicle.sent)] == [10]
    assert d.desk.counts["ftp_nak"] == 8 and d.stats["gcs_ignored"] == 0


def test_the_daemon_answers_no_ftp_frame_that_is_not_a_request_to_its_component():
    d, vehicle, gcs = _daemon()
    gs = Codec(*MAVPROXY)
    frames = [
        _open_ro(target_component=1),  # the autopilot's: its own server answers
        _open_ro(target_system=2),  # another vehicle's companion
        _open_ro(target_system=0, target_component=0),  # a broadcast: ours would race the autopilot's answer
        gs.ftp(1, 191, 1, codec.FTP_NAK, bytes([codec.FTP_ERR_UNKNOWN_COMMAND]), req_opcode=4),  # a reply: never answered
        gs.ftp(1, 191, 1, codec.FTP_ACK, req_opcode=4),
    ]
    for f in frames:
        d.gcs.on_data(f, False)
    d.gcs.on_data(_raw_ftp(struct.pack("<HBBBBBBI", 0, 0, 4, 255, 0, 0, 0, 0)), False)  # malformed: dropped by the codec
    assert _ftp_replies(gcs.sent) == [] and d.desk.counts["ftp_nak"] == 0
    assert d.stats["gcs_ignored"] == len(frames) and d.gcs.codec.rx_errors == {"ftp_malformed": 1}
    d._on_vehicle_data(_open_ro(target_component=1), False)
    assert _ftp_replies(vehicle.sent) == []
