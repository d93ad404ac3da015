"""MAVLink FTP: FILE_TRANSFER_PROTOCOL (110), decoded, and the NAK of a component that has no files.

The companion keeps no files: its parameters are the ``ENC_*`` of PARAM_REQUEST_LIST (``params``).
A ground station first asks a component for its parameter file over MAVLink FTP (MAVProxy:
OpenFileRO ``@PARAM/param.pck?withdefaults=1``) and, when nobody answers, waits for its FTP timeout
(MAVProxy 1.8.75: 10 retries 1 s apart) before it asks by PARAM_REQUEST_LIST; answered with a NAK,
it falls back at once (``companion.operator`` answers, ``ftp_nak``).

The payload, 251 bytes (the MAVLink FTP service's encoding, PX4's and QGroundControl's),
little-endian: ``seq_number`` uint16, ``session`` uint8, ``opcode`` uint8, ``size`` uint8 (of
``data``), ``req_opcode`` uint8, ``burst_complete`` uint8, padding uint8, ``offset`` uint32, then
``data`` (239 bytes, ``size`` of them used).  Opcodes below 128 are requests; a reply is ACK (128) or
NAK (129) with ``req_opcode`` the request's opcode and ``seq_number`` the request's + 1 (a request
sent again, with its number, gets the same reply).  A NAK's ``data[0]`` is the error (``size`` 1),
and with ``FTP_ERR_FAIL_ERRNO`` ``data[1]`` an errno (``size`` 2).

Decoded as ``FtpMessage``; a payload shorter than its header, or a ``size`` beyond the 239 data
bytes, is dropped and counted (``ftp_malformed``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from companion.link.messages.base import Decoder, EncoderBase

FTP_PAYLOAD_LEN = 251
_HEADER = struct.Struct("<HBBBBBBI")  # seq_number, session, opcode, size, req_opcode, burst_complete, padding, offset
FTP_HEADER_LEN = _HEADER.size  # 12
FTP_DATA_LEN = FTP_PAYLOAD_LEN - FTP_HEADER_LEN  # 239

# Opcodes (requests, then the two replies)
FTP_OP_NONE, FTP_OP_TERMINATE_SESSION, FTP_OP_RESET_SESSIONS, FTP_OP_LIST_DIRECTORY, FTP_OP_OPEN_FILE_RO = 0, 1, 2, 3, 4
FTP_OP_READ_FILE, FTP_OP_CREATE_FILE, FTP_OP_WRITE_FILE, FTP_OP_REMOVE_FILE, FTP_OP_CREATE_DIRECTORY = 5, 6, 7, 8, 9
FTP_OP_REMOVE_DIRECTORY, FTP_OP_OPEN_FILE_WO, FTP_OP_TRUNCATE_FILE, FTP_OP_RENAME, FTP_OP_CALC_FILE_CRC32 = 10, 11, 12, 13, 14
FTP_OP_BURST_READ_FILE = 15
FTP_ACK, FTP_NAK = 128, 129

# NAK errors (data[0])
FTP_ERR_NONE, FTP_ERR_FAIL, FTP_ERR_FAIL_ERRNO, FTP_ERR_INVALID_DATA_SIZE, FTP_ERR_INVALID_SESSION = 0, 1, 2, 3, 4
FTP_ERR_NO_SESSIONS_AVAILABLE, FTP_ERR_EOF, FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_EXISTS = 5, 6, 7, 8
FTP_ERR_FILE_PROTECTED, FTP_ERR_FILE_NOT_FOUND = 9, 10


@dataclass(frozen=True)
class FtpMessage:
    """FILE_TRANSFER_PROTOCOL: its addressing and its payload's header; ``data`` the ``size`` bytes used."""

    sysid: int
    compid: int
    target_network: int
    target_system: int
    target_component: int
    seq: int
    session: int
    opcode: int
    req_opcode: int
    burst_complete: int
    offset: int
    data: bytes

    @property
    def is_request(self) -> bool:
        return self.opcode < FTP_ACK


def _ftp(src: int, comp: int, m) -> FtpMessage | str:
    raw = bytes(m.payload)
    if len(raw) < FTP_HEADER_LEN:
        return "ftp_malformed"
    seq, session, opcode, size, req_opcode, burst_complete, _, offset = _HEADER.unpack_from(raw)
    if size > FTP_DATA_LEN or FTP_HEADER_LEN + size > len(raw):
        return "ftp_malformed"
    data = raw[FTP_HEADER_LEN:FTP_HEADER_LEN + size]
    return FtpMessage(src, comp, m.target_network, m.target_system, m.target_component, seq, session, opcode, req_opcode,
                      burst_complete, offset, data)


DECODERS: dict[str, Decoder] = {"FILE_TRANSFER_PROTOCOL": _ftp}


class FtpEncoders(EncoderBase):
    def ftp(self, target_system: int, target_component: int, seq: int, opcode: int, data: bytes = b"", *, session: int = 0,
            req_opcode: int = 0, offset: int = 0, burst_complete: int = 0, target_network: int = 0) -> bytes:
        """One FILE_TRANSFER_PROTOCOL (``size`` is ``len(data)``, at most 239); ``ValueError`` for a header field out of range."""
        if len(data) > FTP_DATA_LEN:
            raise ValueError(f"an FTP payload carries at most {FTP_DATA_LEN} data bytes, got {len(data)}")
        try:
            header = _HEADER.pack(seq, session, opcode, len(data), req_opcode, burst_complete, 0, offset)
        except struct.error as exc:
            raise ValueError(f"FTP header: {exc}") from None
        payload = (header + bytes(data)).ljust(FTP_PAYLOAD_LEN, b"\0")
        return self._pack(self.mav.file_transfer_protocol_encode(target_network, target_system, target_component, payload))

    def ftp_nak(self, request: FtpMessage, error: int, errno: int | None = None) -> bytes:
        """The NAK of ``request``, to its sender: ``error`` (and ``errno`` with ``FTP_ERR_FAIL_ERRNO``) in ``data``."""
        if (error == FTP_ERR_FAIL_ERRNO) != (errno is not None):
            raise ValueError("an errno goes with FTP_ERR_FAIL_ERRNO, and only with it")
        data = bytes([error]) if errno is None else bytes([error, errno])
        return self.ftp(request.sysid, request.compid, (request.seq + 1) & 0xFFFF, FTP_NAK, data, session=request.session,
                        req_opcode=request.opcode, offset=request.offset)
