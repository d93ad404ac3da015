"""A team restarted keeps its mission (companion/mission_store.py), on the fake clock (tests/bench.py):
three PX4 daemons, each with its own state directory, fly a radius update; all three are killed in
flight (their vehicles fail over to hold) and started again with the same state directories: they fly
the update's radius, not the configuration's.  And the team's newest still wins: a restarted daemon
that loads an older mission than its teammates fly takes theirs from the bus, and theirs stay."""

from __future__ import annotations

import dataclasses
import logging

import pytest

from companion.link import codec
from tests.bench import CFG, Bench, run
from tests.test_live_mission import THREE, Gcs, formed, settled


@pytest.fixture
def log(caplog):
    caplog.set_level(logging.INFO)
    return lambda: "\n".join(f"{r.levelname} {r.name}: {r.getMessage()}" for r in caplog.records)


def _cfg(tmp_path, sysid: int):
    return dataclasses.replace(CFG, state_dir=str(tmp_path / f"state-{sysid}"))


def _start(b: Bench, tmp_path, sysids=(1, 2, 3)):
    return {s: b.add_daemon(s, _cfg(tmp_path, s)) for s in sysids}


async def _formed_at_3_m(b: Bench, tmp_path):
    import math

    for s, deg in THREE:
        b.add_vehicle(s, 2 * math.cos(math.radians(deg)), 2 * math.sin(math.radians(deg)))
    ds = _start(b, tmp_path)
    await b.run_until(lambda: all(d.phase.value == "encircle" for d in ds.values()), 60, "three engaged")
    await settled(b, formed(b, 2.0), 60, "the team formed on the configured circle")
    Gcs(b, 1).param_set(codec.PARAM_ENC_RADIUS, 3.0)
    await b.run_until(lambda: all(d.desk.spec.seq == 1 for d in ds.values()), 2, "the team to agree on mission 1")
    await settled(b, formed(b, 3.0), 60, "the team re-formed on the 3 m circle")
    assert all(d.desk.counts["store_saved"] == 1 for d in ds.values())  # each saved the mission it flew, once
    return ds


def test_the_whole_team_restarted_in_flight_flies_the_last_updates_radius(tmp_path, log):
    async def scenario(b: Bench):
        await _formed_at_3_m(b, tmp_path)
        for s, _ in THREE:
            b.kill_daemon(s)
        await b.run_until(lambda: all(b.mode(s) == "AUTO.LOITER" for s, _ in THREE), 10, "the vehicles to fail over to hold")
        before = log()
        ds = _start(b, tmp_path)
        for s, d in ds.items():  # from the start, before any teammate is heard
            assert (d.desk.spec.seq, d.desk.spec.origin_sysid, d.desk.spec.radius_m) == (1, 1, 3.0), s
            assert d.desk.counts["store_loaded"] == 1
        said = log()[len(before):]
        assert said.count("flying the mission saved in") == 3 and "WARNING" not in said
        await b.run_until(lambda: all(d.phase.value == "encircle" for d in ds.values()), 30, "the three to take their vehicles back")
        t = await settled(b, formed(b, 3.0), 60, "the restarted team on the 3 m circle")
        print(f"restarted team on r 3 m in {t:.1f} s")
        assert not formed(b, 2.0, radius_tol_m=0.5)()  # not the configuration's circle
        assert all(d.desk.spec.seq == 1 for d in ds.values()) and all(d.desk.counts["store_saved"] == 0 for d in ds.values())
        assert b.closest[0] >= CFG.mission.min_separation_m
    run(scenario)


def test_a_teammates_newer_mission_on_the_bus_wins_over_the_loaded_one_and_an_older_one_does_not(tmp_path, log):
    async def scenario(b: Bench):
        ds = await _formed_at_3_m(b, tmp_path)
        b.kill_daemon(3)  # misses the next update: its file keeps mission 1
        await b.run_until(lambda: not b.alive(3), 1, "daemon 3 gone")
        Gcs(b, 2).param_set(codec.PARAM_ENC_RADIUS, 4.0)
        await b.run_until(lambda: all(ds[s].desk.spec.seq == 2 for s in (1, 2)), 2, "1 and 2 to agree on mission 2")
        for s in (1, 2):
            b.kill_daemon(s)
        before = log()
        ds = _start(b, tmp_path)
        assert {s: d.desk.spec.seq for s, d in ds.items()} == {1: 2, 2: 2, 3: 1}  # each its own file
        await b.run_until(lambda: all(d.desk.spec.seq == 2 for d in ds.values()), 5, "daemon 3 to take the team's newer mission")
        assert "teammate 1 shares a newer mission" in log()[len(before):] or "teammate 2 shares a newer mission" in log()[len(before):]
        await settled(b, formed(b, 4.0), 90, "the restarted team on the 4 m circle")
        # daemon 3's older mission 1, shared at its start, moved no one back; its file now holds mission 2
        assert all((d.desk.spec.seq, d.desk.spec.origin_sysid, d.desk.spec.radius_m) == (2, 2, 4.0) for d in ds.values())
        assert ds[3].desk.counts["store_saved"] == 1 and ds[1].desk.counts["store_saved"] == 0
        assert ds[3].store is not None and ds[3].store.load() == ds[3].desk.spec
    run(scenario)


def test_a_foreign_file_is_warned_about_and_the_configuration_flown(tmp_path, log):
    async def scenario(b: Bench):
        b.add_vehicle(1, 2.0, 0.0)
        state = tmp_path / "state-1"
        state.mkdir()
        (state / "mission.json").write_text('{"format": "companion-mission", "version": 1, "team": {"name": "other"}}')
        d = b.add_daemon(1, _cfg(tmp_path, 1))
        assert d.desk.spec.seq == 0 and d.desk.counts["store_refused"] == 1
        assert f"WARNING companion.mission_store: {state / 'mission.json'}: another team's mission" in log()
        await b.run_until(lambda: d.phase.value == "encircle", 60, "engaged")
    run(scenario)
