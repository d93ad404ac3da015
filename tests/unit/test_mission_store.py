"""The saved mission (companion/mission_store.py) in a real temporary directory: written atomically (a crash
between the write and the rename leaves the old file whole), read back exactly, and every file this vehicle
may not fly (corrupt, another format or version, another team, another vehicle, a refused value) warned
about, naming the file and why, with the configuration's mission flown instead; a directory that cannot be
written is counted and logged, never raised."""

from __future__ import annotations

import dataclasses
import errno
import json
import logging
import os

import pytest

from companion import mission_store
from companion.config import load_companion
from companion.control.settings import Target
from companion.mission import MissionSpec
from companion.mission_store import FILE_NAME, MissionStore
from tests.conftest import CONFIGS

CFG = load_companion(CONFIGS / "companion.yaml")  # north/east target, 1 m separation, radius 1-30 m
SITL_CFG = load_companion(CONFIGS / "sitl" / "arducopter.yaml")  # latitude/longitude target
SPEC = MissionSpec(3, 2, Target(north_m=1.5, east_m=-2.25), 3.0, -0.1, None)


def store(tmp_path, cfg=CFG, sysid: int = 1) -> MissionStore:
    return MissionStore(tmp_path / "state", sysid, cfg)


def test_a_saved_mission_is_read_back_exactly(tmp_path):
    s = store(tmp_path)
    assert s.save(SPEC, 3) and s.counts["store_saved"] == 1
    assert store(tmp_path).load() == SPEC
    doc = json.loads(s.path.read_text())
    assert (doc["format"], doc["version"], doc["sysid"], doc["team_size"]) == ("companion-mission", 1, 1, 3)
    assert doc["team"] == {"name": "encircle", "bus": "127.255.255.255:14660", "key": None}
    assert oct(s.path.stat().st_mode & 0o777) == "0o600" and not s.tmp_path.exists()


def test_a_latitude_longitude_mission_and_a_followed_system_are_read_back_exactly(tmp_path):
    geo = MissionSpec(7, 3, Target(lat_deg=47.3978319, lon_deg=8.5457261), 2.9999999, 0.15000000596, 200)
    s = store(tmp_path, SITL_CFG)
    assert s.save(geo, 3)
    assert store(tmp_path, SITL_CFG).load() == geo


def test_no_file_is_the_configurations_mission_said_as_info(tmp_path, caplog):
    caplog.set_level(logging.INFO)
    assert store(tmp_path).load() is None
    assert [r.levelname for r in caplog.records] == ["INFO"] and "no saved mission" in caplog.text


class Crash(BaseException):
    """The power goes: nothing after this point runs (not an OSError: the store must not catch it)."""


@pytest.mark.parametrize("at", ["replace", "fsync"])
def test_a_crash_before_the_rename_leaves_the_old_mission_whole(tmp_path, monkeypatch, at):
    s = store(tmp_path)
    assert s.save(SPEC, 3)
    newer = dataclasses.replace(SPEC, seq=4, radius_m=5.0)

    def crash(*args):
        raise Crash()

    monkeypatch.setattr(mission_store.os, at, crash)
    with pytest.raises(Crash):
        s.save(newer, 3)
    monkeypatch.undo()
    assert s.tmp_path.exists()  # what was being written is left beside it...
    assert store(tmp_path).load() == SPEC  # ...and the file is the old mission, whole
    assert store(tmp_path).save(newer, 3) and store(tmp_path).load() == newer  # the next save goes through
    assert sorted(p.name for p in s.dir.iterdir()) == [FILE_NAME]


def test_a_crash_after_the_rename_has_the_new_mission(tmp_path, monkeypatch):
    s = store(tmp_path)
    assert s.save(SPEC, 3)
    newer = dataclasses.replace(SPEC, seq=4, radius_m=5.0)
    real_open = os.open

    def open_then_crash_on_the_directory(path, flags, *mode):
        if flags & os.O_DIRECTORY:
            raise Crash()
        return real_open(path, flags, *mode)

    monkeypatch.setattr(mission_store.os, "open", open_then_crash_on_the_directory)
    with pytest.raises(Crash):
        s.save(newer, 3)
    monkeypatch.undo()
    assert store(tmp_path).load() == newer


def _written(tmp_path, edit, cfg=CFG) -> MissionStore:
    s = store(tmp_path, cfg)
    assert s.save(SPEC if cfg is CFG else dataclasses.replace(SPEC, target=Target(lat_deg=47.397742, lon_deg=8.545594)), 3)
    doc = json.loads(s.path.read_text())
    edit(doc)
    s.path.write_text(json.dumps(doc))
    return s


def _set(path: str, value):
    def edit(doc):
        *keys, last = path.split(".")
        d = doc
        for k in keys:
            d = d[k]
        d[last] = value
    return edit


@pytest.mark.parametrize("edit, why", [
    (_set("version", 2), "format version 2, this companion reads version 1"),
    (_set("format", "something-else"), "not a saved mission"),
    (_set("team.name", "other"), "another team's mission: team.name 'other'"),
    (_set("team.bus", "10.0.0.255:14660"), "another team's mission: team.bus '10.0.0.255:14660'"),
    (_set("team.key", "ab:cd"), "another team's mission: team.key 'ab:cd'"),
    (_set("sysid", 2), "written by vehicle 2, this is vehicle 1"),
    (_set("mission.radius_m", 100.0), "refused: radius: 100 m is outside mission.limits [1, 30] m"),
    (_set("mission.radius_m", 0.4), "refused: radius"),  # 3 vehicles 0.69 m apart: under the separation
    (_set("mission.rate_rad_s", 1.0), "refused: rate"),
    (_set("mission.radius_m", "3"), "mission.radius_m: expected a finite number, got '3'"),
    (_set("mission.seq", 0), "mission.seq: expected an integer 1-16777215, got 0"),
    (_set("mission.seq", True), "mission.seq: expected an integer"),
    (_set("mission.follow_sysid", 1), "refused: follow"),  # itself (and no GPS origin about a north/east target)
    (_set("mission.target", {"north_m": 600.0, "east_m": 0.0}), "refused: target: 600.0 m from the configured target"),
    (_set("mission.target", {"north_m": 1.0}), "mission.target: expected {lat_deg, lon_deg} or {north_m, east_m}"),
    (_set("mission", None), "mission: expected a mapping"),
])
def test_a_file_this_vehicle_may_not_fly_is_warned_about_naming_it_and_the_config_is_flown(tmp_path, caplog, edit, why):
    s = _written(tmp_path, edit)
    caplog.set_level(logging.INFO)
    assert s.load() is None
    (rec,) = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert rec.levelname == "WARNING" and rec.getMessage().startswith(f"{s.path}: ") and why in rec.getMessage(), rec.getMessage()
    assert rec.getMessage().endswith("flying the configuration's mission") and s.counts["store_refused"] == 1


def test_a_retarget_beyond_the_fence_about_a_latitude_longitude_target_is_refused_at_load(tmp_path, caplog):
    s = _written(tmp_path, _set("mission.target", {"lat_deg": 47.40274, "lon_deg": 8.545594}), SITL_CFG)  # 556 m north
    assert s.load() is None
    assert "refused: target: 555.7 m from the configured target" in caplog.text and "mission.limits.target_max_distance_m 500" in caplog.text


@pytest.mark.parametrize("content", [b"", b"{\"format\": \"companion-mission\", \"vers", b"\xff\xfe not text", b"[1, 2]"])
def test_a_corrupt_file_is_warned_about_naming_it(tmp_path, caplog, content):
    s = store(tmp_path)
    s.dir.mkdir()
    s.path.write_bytes(content)
    assert s.load() is None
    assert f"{s.path}: not a saved mission" in caplog.text and s.counts["store_refused"] == 1


def test_a_file_of_another_team_key_is_foreign(tmp_path, caplog):
    s = store(tmp_path)
    assert s.save(SPEC, 3)
    signed = dataclasses.replace(CFG, team_key=bytes(range(32)))
    assert MissionStore(s.dir, 1, signed).load() is None
    assert "another team's mission: team.key None" in caplog.text


def test_an_unwritable_directory_is_counted_and_logged_not_raised(tmp_path, caplog):
    blocked = tmp_path / "not-a-dir"
    blocked.write_text("a file where the state directory should be")
    s = MissionStore(blocked / "state", 1, CFG)
    assert s.save(SPEC, 3) is False and s.save(SPEC, 3) is False
    assert s.counts["store_failed"] == 2 and s.counts["store_saved"] == 0
    levels = [r.levelname for r in caplog.records if "cannot save mission 3" in r.getMessage()]
    assert levels == ["ERROR", "WARNING"] and str(s.path) in caplog.text  # an error once, until a save succeeds


@pytest.mark.parametrize("call, err", [("open", errno.EROFS), ("fsync", errno.ENOSPC), ("replace", errno.EIO)])
def test_a_read_only_or_full_disk_is_counted_and_logged_and_the_old_file_kept(tmp_path, monkeypatch, caplog, call, err):
    s = store(tmp_path)
    assert s.save(SPEC, 3)

    def fail(*args):
        raise OSError(err, os.strerror(err))

    monkeypatch.setattr(mission_store.os, call, fail)
    assert s.save(dataclasses.replace(SPEC, seq=4), 3) is False and s.counts["store_failed"] == 1
    monkeypatch.undo()
    assert f"cannot save mission 4 to {s.path}: {os.strerror(err)}" in caplog.text
    assert store(tmp_path).load() == SPEC and not s.tmp_path.exists()


def test_state_dir_in_the_config_is_relative_to_the_file_and_an_empty_one_names_file_and_key(tmp_path):
    from companion.errors import ConfigError

    text = (CONFIGS / "companion.yaml").read_text().replace("model: qball.yaml", f"model: {CONFIGS / 'qball.yaml'}").replace(
        "control: control.yaml", f"control: {CONFIGS / 'control.yaml'}")
    cfg_file = tmp_path / "companion.yaml"
    cfg_file.write_text(text + "state_dir: state\n")
    assert load_companion(cfg_file).state_dir == str(tmp_path / "state")
    assert CFG.state_dir is None  # the shipped file keeps nothing (the systemd unit gives --state-dir)
    cfg_file.write_text(text + "state_dir: ''\n")
    with pytest.raises(ConfigError, match="state_dir: expected a directory"):
        load_companion(cfg_file)


def test_the_daemons_state_dir_flag_refuses_an_empty_directory(capsys):
    from companion import cli

    assert cli.main(["--sysid", "1", "--state-dir", ""]) == cli.EXIT_USAGE
    assert "--state-dir: expected a directory" in capsys.readouterr().err
