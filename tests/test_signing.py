"""MAVLink 2 signing: the codec's checks (each rejection reason), key files, `companion keygen`."""

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.config import ConfigError, load_companion
from companion.link.codec import (
    NEW_STREAM_MAX_AGE_S,
    Codec,
    LocalPosition,
    TeamShare,
    signing_timestamp,
)
from companion.link.signing import KEY_BYTES, fingerprint, load_key, write_key
from tests.conftest import CONFIGS, REPO

KEY = bytes(range(32))
WRONG = bytes(range(1, 33))


class Clock:
    def __init__(self, t: float = 1.7e9) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


def share(cd: Codec, t_usec: int = 1000, angle: float = 0.5) -> bytes:
    return cd.team_share("encircle", t_usec, angle, 0.15, 2.0)


def timestamp_of(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


# -- the codec -------------------------------------------------------------------


def test_signed_round_trip_and_frame_layout():
    clock = Clock()
    tx, rx = Codec(2, 191, KEY, link_id=1, clock=clock), Codec(1, 191, KEY, link_id=1, clock=clock)
    frame = share(tx)
    assert frame[0] == 0xFD and frame[2] & 0x01  # MAVLink 2, "signed" incompat flag
    assert frame[-13] == 1  # link id
    assert abs(timestamp_of(frame) - signing_timestamp(clock.t)) <= 1
    msgs = rx.decode(frame)
    assert msgs == [TeamShare(2, "encircle", 1000, pytest.approx(0.5), pytest.approx(0.15), 2.0)]
    assert not rx.rx_errors
    # every message type goes through the same path
    pos = tx.local_position(1234, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
    assert isinstance(rx.decode(pos)[0], LocalPosition)
    assert not rx.rx_errors


def test_unsigned_frame_rejected_and_counted():
    rx = Codec(1, 191, KEY)
    assert rx.decode(share(Codec(4, 191))) == []
    assert rx.rx_errors == {"unsigned": 1}


def test_wrong_key_rejected_as_bad_signature():
    rx = Codec(1, 191, KEY)
    assert rx.decode(share(Codec(4, 191, WRONG))) == []
    assert rx.rx_errors == {"bad_signature": 1}


def test_altered_frame_with_fixed_crc_is_a_bad_signature():
    """An attacker who rewrites the payload and recomputes the CRC still cannot sign."""
    from pymavlink.dialects.v20 import common as mavlink

    frame = bytearray(share(Codec(2, 191, KEY), angle=0.5))
    body_end = len(frame) - 2 - 13
    frame[32] ^= 0x40  # a byte of the payload (data[0], the angle: after time_usec, array_id and name)
    crc = mavlink.x25crc(frame[1:body_end])
    crc.accumulate(bytes([mavlink.MAVLink_debug_float_array_message.crc_extra]))
    frame[body_end:body_end + 2] = crc.crc.to_bytes(2, "little")
    rx = Codec(1, 191, KEY)
    assert rx.decode(bytes(frame)) == []
    assert rx.rx_errors == {"bad_signature": 1}
    # and the same codec without a key would have believed it: the CRC is right
    assert len(Codec(1, 191).decode(bytes(frame))) == 1


def test_replay_of_the_same_frame_and_of_an_older_one():
    tx, rx = Codec(2, 191, KEY), Codec(1, 191, KEY)
    first, second = share(tx, 1000), share(tx, 2000)
    assert timestamp_of(second) > timestamp_of(first)
    assert len(rx.decode(second)) == 1
    assert rx.decode(second) == []  # the same frame again
    assert rx.decode(first) == []  # an older one from the same stream
    assert rx.rx_errors == {"replay": 2}
    assert len(rx.decode(share(tx, 3000))) == 1  # the sender's next frame still passes


def test_streams_are_per_sysid_compid_and_link_id():
    clock = Clock()
    rx = Codec(1, 191, KEY, clock=clock)
    a, b = Codec(2, 191, KEY, link_id=0, clock=clock), Codec(2, 191, KEY, link_id=1, clock=clock)
    late_b = share(b)
    assert len(rx.decode(share(a))) == 1
    clock.t += 1.0
    assert len(rx.decode(share(a))) == 1
    # b's frame is older than a's last one, but it is another stream (link id 1): accepted
    assert len(rx.decode(late_b)) == 1
    assert not rx.rx_errors


def test_new_stream_older_than_a_minute_is_a_replay():
    """A frame recorded long ago, replayed to a receiver that never heard that sender."""
    clock = Clock()
    recorded = share(Codec(2, 191, KEY, clock=clock))
    clock.t += NEW_STREAM_MAX_AGE_S + 5
    rx = Codec(1, 191, KEY, clock=clock)
    assert rx.decode(recorded) == []
    assert rx.rx_errors == {"replay": 1}
    # within the minute a new stream is accepted (clocks of teammates differ a little)
    clock2 = Clock()
    recent = share(Codec(3, 191, KEY, clock=clock2))
    clock2.t += NEW_STREAM_MAX_AGE_S - 5
    assert len(Codec(1, 191, KEY, clock=clock2).decode(recent)) == 1


def test_forged_future_timestamp_does_not_lock_out_the_real_sender():
    """pymavlink records a stream's timestamp before checking the signature; we do not."""
    from pymavlink.dialects.v20 import common as mavlink

    genuine = Codec(2, 191, KEY)
    rx = Codec(1, 191, KEY)
    forged = bytearray(share(genuine))
    forged[-12:-6] = (2**48 - 1).to_bytes(6, "little")  # far future, same stream, signature now wrong
    assert rx.decode(bytes(forged)) == []
    assert rx.rx_errors == {"bad_signature": 1}
    assert len(rx.decode(share(genuine, 5000))) == 1
    # what pymavlink itself would do with the same two frames
    mav = mavlink.MAVLink(None)
    mav.robust_parsing = True
    mav.signing.secret_key = KEY
    mav.parse_buffer(bytes(forged))
    later = mav.parse_buffer(share(genuine, 6000))
    assert later and later[0].get_type() == "BAD_DATA"


def test_outgoing_timestamps_strictly_increase_and_follow_the_clock():
    clock = Clock()
    tx = Codec(2, 191, KEY, clock=clock)
    stamps = [timestamp_of(share(tx, i)) for i in range(50)]  # many frames within one clock tick
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    clock.t -= 10.0  # the wall clock steps back: timestamps still never repeat
    assert timestamp_of(share(tx)) > stamps[-1]
    clock.t += 100.0
    assert timestamp_of(share(tx)) >= signing_timestamp(clock.t)


def test_restarted_sender_is_accepted_by_a_receiver_that_remembers_it():
    """A daemon restart: a new codec, same key, later wall clock -> timestamps past the old ones."""
    clock = Clock()
    rx = Codec(1, 191, KEY, clock=clock)
    before = Codec(2, 191, KEY, clock=clock)
    for i in range(100):
        assert rx.decode(share(before, i + 1))
    clock.t += 0.5
    after = Codec(2, 191, KEY, clock=clock)
    assert len(rx.decode(share(after, 1))) == 1
    assert not rx.rx_errors


def test_sequence_numbers_advance():
    tx = Codec(2, 191)
    assert [share(tx)[4] for _ in range(3)] == [0, 1, 2]


def test_codec_refuses_a_short_key():
    with pytest.raises(ValueError, match="32 bytes"):
        Codec(1, 191, b"short")


def test_signed_sender_to_unsigned_receiver_still_decodes():
    """A ground station without the key still reads a signed stream (it just cannot check it)."""
    assert len(Codec(255, 190).decode(share(Codec(2, 191, KEY)))) == 1


# -- key files -------------------------------------------------------------------


def make_key(path: Path, data: bytes = KEY, mode: int = 0o600) -> Path:
    path.write_bytes(data)
    path.chmod(mode)
    return path


def test_load_key_accepts_a_0600_or_0400_file(tmp_path):
    assert load_key(make_key(tmp_path / "k"), "c.yaml", "team.signing_key_file") == KEY
    assert load_key(make_key(tmp_path / "k2", mode=0o400), "c.yaml", "team.signing_key_file") == KEY


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o644, 0o602])
def test_load_key_refuses_group_or_other_access(tmp_path, mode):
    p = make_key(tmp_path / "team.key", mode=mode)
    with pytest.raises(ConfigError) as e:
        load_key(p, "c.yaml", "team.signing_key_file")
    msg = str(e.value)
    assert msg.startswith("c.yaml: team.signing_key_file: ") and str(p) in msg
    assert f"{mode:04o}" in msg and "0600" in msg


@pytest.mark.parametrize("size", [0, 16, 31, 33, 64])
def test_load_key_refuses_wrong_size(tmp_path, size):
    p = make_key(tmp_path / "k", os.urandom(size))
    with pytest.raises(ConfigError, match=r"expected exactly 32 raw bytes"):
        load_key(p, "c.yaml", "vehicle.signing_key_file")


def test_load_key_refuses_missing_file_and_directory(tmp_path):
    with pytest.raises(ConfigError, match=r"c.yaml: team.signing_key_file: .*nope.key: key file not found"):
        load_key(tmp_path / "nope.key", "c.yaml", "team.signing_key_file")
    d = tmp_path / "dir"
    d.mkdir(mode=0o700)
    with pytest.raises(ConfigError, match="regular file"):
        load_key(d, "c.yaml", "team.signing_key_file")


def write_companion(tmp_path: Path, team: dict | None = None, vehicle: dict | None = None) -> Path:
    data = yaml.safe_load((CONFIGS / "companion.yaml").read_text())
    data["model"] = str(CONFIGS / "qball.yaml")
    data["control"] = str(CONFIGS / "control.yaml")
    data["team"].update(team or {})
    data["vehicle"].update(vehicle or {})
    p = tmp_path / "companion.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_companion_config_loads_keys_relative_to_the_config_file(tmp_path):
    make_key(tmp_path / "team.key")
    make_key(tmp_path / "fc.key", WRONG)
    cfg = load_companion(write_companion(tmp_path, {"signing_key_file": "team.key"}, {"signing_key_file": str(tmp_path / "fc.key")}))
    assert cfg.team_key == KEY and cfg.vehicle_key == WRONG
    assert KEY.hex() not in repr(cfg)  # never printed with the config
    plain = load_companion(write_companion(tmp_path))
    assert plain.team_key is None and plain.vehicle_key is None


def test_daemon_refuses_to_start_with_a_readable_key(tmp_path):
    make_key(tmp_path / "team.key", mode=0o644)
    cfg = write_companion(tmp_path, {"signing_key_file": "team.key"})
    r = subprocess.run([sys.executable, "-m", "companion", "--sysid", "1", "--config", str(cfg)],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2
    assert f"companion: config error: {cfg}: team.signing_key_file: {tmp_path / 'team.key'}: key file is accessible by group or others (mode 0644)" in r.stderr
    assert "Traceback" not in r.stderr


def test_sim_vehicle_refuses_a_bad_key(tmp_path):
    p = make_key(tmp_path / "fc.key", b"x" * 10)
    r = subprocess.run([sys.executable, "-m", "sim_vehicle", "--sysid", "1", "--signing-key", str(p)],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2
    assert "--signing-key" in r.stderr and "expected exactly 32 raw bytes, the file has 10 bytes" in r.stderr


# -- keygen ----------------------------------------------------------------------


def keygen(*args: str):
    return subprocess.run([sys.executable, "-m", "companion", "keygen", *args], capture_output=True, text=True, timeout=60, cwd=REPO)


def test_keygen_writes_a_loadable_0600_key_and_prints_only_a_fingerprint(tmp_path):
    p = tmp_path / "team.key"
    old = os.umask(0)  # even with a permissive umask
    try:
        r = keygen(str(p))
    finally:
        os.umask(old)
    assert r.returncode == 0, r.stderr
    key = p.read_bytes()
    assert len(key) == KEY_BYTES and stat.S_IMODE(p.stat().st_mode) == 0o600
    assert load_key(p, "c.yaml", "team.signing_key_file") == key
    assert fingerprint(key) in r.stdout
    assert key.hex() not in r.stdout + r.stderr


def test_keygen_refuses_to_overwrite_without_force(tmp_path):
    p = make_key(tmp_path / "team.key")
    r = keygen(str(p))
    assert r.returncode == 2 and "exists" in r.stderr and "--force" in r.stderr
    assert p.read_bytes() == KEY
    r = keygen(str(p), "--force")
    assert r.returncode == 0
    assert p.read_bytes() != KEY and stat.S_IMODE(p.stat().st_mode) == 0o600
    assert [x.name for x in tmp_path.iterdir()] == ["team.key"]  # no temporary file left


def test_write_key_gives_fresh_keys(tmp_path):
    keys = {write_key(tmp_path / f"k{i}") for i in range(5)}
    assert len(keys) == 5


def test_keygen_refuses_a_symlink_target(tmp_path):
    target = tmp_path / "elsewhere"
    (tmp_path / "link.key").symlink_to(target)
    r = keygen(str(tmp_path / "link.key"))
    assert r.returncode == 2 and not target.exists()
