"""The last mission this daemon flew, kept in its state directory, so a team restarted keeps its mission.

Without it a daemon starts from its configuration's mission (sequence 0) and flies a newer one only
when a teammate shares it: a team whose daemons all restart (a power cycle, an upgrade) would fly its
configuration again.  So every mission the daemon starts to fly (``MissionDesk._fly``: an accepted
update, or a teammate's newer mission heard on the bus) is written to ``STATE_DIR/mission.json``:
a temporary file in the same directory, fsync'ed, renamed over the old one (``os.replace``), then the
directory fsync'ed, so after a crash or a power cut the file is the old mission or the new one,
whole.  A failed write (a read-only or full disk) is logged and counted (``store_failed``), and the
daemon flies on.

At start (``load``) the file is read back and checked as an update would be: its format and
version, the team it belongs to (the team's name, its bus address and port, the team key's
fingerprint), the vehicle that wrote it, every field's type, and ``companion.mission.check`` (the
config's ``mission.limits``, the separation with the team size it was flown with, the fence about the
configured target).  A file that fails any of these gets one WARNING naming it and why, and the
configuration's mission is flown.  A loaded mission is flown and shared like an accepted one: a
teammate's newer mission on the bus replaces it, an older one does not.

The file (``FORMAT``, version ``VERSION``)::

    {"format": "companion-mission", "version": 1,
     "team": {"name": "encircle", "bus": "127.255.255.255:14660", "key": null},
     "sysid": 1, "team_size": 3, "saved_utc": "2026-12-23T18:40:00Z",
     "mission": {"seq": 1, "origin_sysid": 1, "radius_m": 3.0, "rate_rad_s": 0.15,
                 "target": {"lat_deg": 47.3977419, "lon_deg": 8.5455938}, "follow_sysid": null}}

``target`` is ``{"north_m", "east_m"}`` for a target in the team's local frame.  The numbers are the
mission as the team bus carries it (float32 radius and rate), written as Python floats: read back
exactly.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from companion.config import CompanionConfig
from companion.control.settings import Target
from companion.mission import MAX_SEQ, MissionSpec, Refused, ToLocal, check

log = logging.getLogger(__name__)

FORMAT = "companion-mission"
VERSION = 1
FILE_NAME = "mission.json"


class Unusable(ValueError):
    """A saved mission that will not be flown; the message says why."""


def team_identity(cfg: CompanionConfig) -> dict[str, Any]:
    """The team bus a mission belongs to: its name, address and port, and the team key's fingerprint (None: unsigned)."""
    key = None
    if cfg.team_key is not None:
        from companion.link.signing import fingerprint

        key = fingerprint(cfg.team_key)
    return {"name": cfg.team.name, "bus": f"{cfg.team.broadcast_address}:{cfg.team.port}", "key": key}


def _to_local_for_check(cfg: CompanionConfig) -> ToLocal | None:
    """What ``check`` places latitude/longitude in before the vehicle's GPS origin is known: the generic frame
    about a latitude/longitude configured target (the fence's distances in metres); None for a north/east one."""
    t = cfg.mission.target
    if t.lat_deg is None or t.lon_deg is None:
        return None
    from companion.geo import to_ned

    lat0, lon0 = t.lat_deg, t.lon_deg
    return lambda lat, lon: to_ned(lat0, lon0, lat, lon)


class MissionStore:
    """``STATE_DIR/mission.json`` of daemon ``sysid``: ``save`` each mission flown, ``load`` the last one at start."""

    def __init__(self, state_dir: str | Path, sysid: int, cfg: CompanionConfig, counts: Counter[str] | None = None) -> None:
        self.dir = Path(state_dir)
        self.path = self.dir / FILE_NAME
        self.tmp_path = self.dir / f".{FILE_NAME}.tmp"
        self.sysid = sysid
        self.cfg = cfg
        self.counts: Counter[str] = counts if counts is not None else Counter()
        self._failing = False  # the last save failed (said once as an error until one succeeds)

    # -- writing -------------------------------------------------------------------

    def document(self, spec: MissionSpec, team_size: int) -> dict[str, Any]:
        t = spec.target
        target = ({"lat_deg": t.lat_deg, "lon_deg": t.lon_deg} if t.lat_deg is not None and t.lon_deg is not None
                  else {"north_m": t.north_m, "east_m": t.east_m})
        return {
            "format": FORMAT, "version": VERSION, "team": team_identity(self.cfg), "sysid": self.sysid,
            "team_size": max(int(team_size), 1),
            "saved_utc": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "mission": {"seq": spec.seq, "origin_sysid": spec.origin_sysid, "radius_m": float(spec.radius_m),
                        "rate_rad_s": float(spec.rate_rad_s), "target": target, "follow_sysid": spec.follow_sysid},
        }

    def save(self, spec: MissionSpec, team_size: int) -> bool:
        """Write ``spec`` atomically (temporary file, fsync, rename, fsync of the directory); False if it failed
        (logged and counted: the daemon flies on)."""
        data = (json.dumps(self.document(spec, team_size), indent=1) + "\n").encode()
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.tmp_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(self.tmp_path, self.path)
            dfd = os.open(self.dir, os.O_RDONLY | os.O_DIRECTORY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError as exc:
            self.counts["store_failed"] += 1
            say = log.warning if self._failing else log.error
            say("cannot save mission %d to %s: %s (flying it still; a restart would not find it)",
                spec.seq, self.path, exc.strerror or exc)
            self._failing = True
            try:
                self.tmp_path.unlink(missing_ok=True)
            except OSError:
                pass
            return False
        if self._failing:
            log.warning("saved mission %d to %s again", spec.seq, self.path)
        self._failing = False
        self.counts["store_saved"] += 1
        return True

    # -- reading -------------------------------------------------------------------

    def load(self) -> MissionSpec | None:
        """The saved mission if there is one this vehicle may fly; else None (a WARNING naming the file and why)."""
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            log.info("no saved mission in %s: flying the configuration's", self.path)
            return None
        except OSError as exc:
            self._unusable(f"cannot read it: {exc.strerror or exc}")
            return None
        try:
            spec = self.parse(raw)
        except Unusable as exc:
            self._unusable(str(exc))
            return None
        self.counts["store_loaded"] += 1
        return spec

    def _unusable(self, why: str) -> None:
        self.counts["store_refused"] += 1
        log.warning("%s: %s; flying the configuration's mission", self.path, why)

    def parse(self, raw: bytes) -> MissionSpec:
        """The mission in a saved file's bytes, checked (``Unusable``: why not)."""
        try:
            doc = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError) as exc:
            raise Unusable(f"not a saved mission (invalid JSON: {exc})") from None
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise Unusable(f"not a saved mission (expected \"format\": {FORMAT!r})")
        if doc.get("version") != VERSION:
            raise Unusable(f"format version {doc.get('version')!r}, this companion reads version {VERSION}")
        ours = team_identity(self.cfg)
        team = doc.get("team")
        if not isinstance(team, dict):
            raise Unusable("team: expected a mapping")
        for key, what in (("name", "team.name"), ("bus", "team.broadcast_address:team.port"), ("key", "the team key's fingerprint")):
            if team.get(key) != ours[key]:
                raise Unusable(f"another team's mission: team.{key} {team.get(key)!r}, this daemon's {what} is {ours[key]!r}")
        if doc.get("sysid") != self.sysid:
            raise Unusable(f"written by vehicle {doc.get('sysid')!r}, this is vehicle {self.sysid} (each keeps its own state directory)")
        team_size = _integer(doc, "team_size", 1, 255)
        m = doc.get("mission")
        if not isinstance(m, dict):
            raise Unusable("mission: expected a mapping")
        spec = MissionSpec(
            _integer(m, "seq", 1, MAX_SEQ, "mission."), _integer(m, "origin_sysid", 1, 255, "mission."),
            _target(m.get("target")), _number(m, "radius_m"), _number(m, "rate_rad_s"),
            None if m.get("follow_sysid") is None else _integer(m, "follow_sysid", 1, 255, "mission."))
        try:
            check(spec, self.cfg.mission, self.cfg.control.separation, team_size, _to_local_for_check(self.cfg), self.sysid)
        except Refused as exc:
            raise Unusable(f"refused: {exc}") from None
        return spec


def _integer(d: dict, key: str, lo: int, hi: int, prefix: str = "") -> int:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise Unusable(f"{prefix}{key}: expected an integer {lo}-{hi}, got {v!r}")
    return v


def _number(d: dict, key: str, prefix: str = "mission.") -> float:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise Unusable(f"{prefix}{key}: expected a finite number, got {v!r}")
    return float(v)


def _target(t: Any) -> Target:
    if isinstance(t, dict) and set(t) == {"lat_deg", "lon_deg"}:
        lat, lon = _number(t, "lat_deg", "mission.target."), _number(t, "lon_deg", "mission.target.")
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise Unusable(f"mission.target: latitude/longitude out of range, got {lat!r}, {lon!r}")
        return Target(lat_deg=lat, lon_deg=lon)
    if isinstance(t, dict) and set(t) == {"north_m", "east_m"}:
        return Target(north_m=_number(t, "north_m", "mission.target."), east_m=_number(t, "east_m", "mission.target."))
    raise Unusable(f"mission.target: expected {{lat_deg, lon_deg}} or {{north_m, east_m}}, got {t!r}")
