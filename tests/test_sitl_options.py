"""``companion sitl`` without a SITL: what it gives the autopilots at boot (the companion's PX4 SIH
estimator settings by default, nothing of it with ``--stock`` or ``--launcher-tuning``), the usage
errors of ``--boot-param``, its time to re-form (``report.settled_after``, the lab's one
definition of "for good", on SITL-like samples), the heights it records (truth and estimate, in
tracks.csv's ``up_m``), and how close the vehicles came (``closest_approach``: 3D and horizontal)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion import cli
from companion.lab import report, sitl


def _opts(**kw) -> sitl.SitlOptions:
    return sitl.SitlOptions(kind=kw.pop("kind", "px4"), config=Path("configs/sitl/px4-sih.yaml"), **kw)


def test_px4_gets_the_sih_estimator_settings_then_the_users_boot_params():
    assert _opts().px4_boot_params == sitl.PX4_SIH_TUNING
    assert dict(sitl.PX4_SIH_TUNING) == {"EKF2_DELAY_MAX": 20.0, "EKF2_ASP_DELAY": 0.0, "EKF2_TAU_VEL": 0.05, "EKF2_TAU_POS": 0.1}
    assert _opts(boot_params=(("EKF2_TAU_VEL", 0.2),)).px4_boot_params[-1] == ("EKF2_TAU_VEL", 0.2)  # the user's come last: they win


def test_stock_and_launcher_tuning_get_none_of_the_companions_settings():
    assert _opts(stock=True).px4_boot_params == ()
    assert _opts(launcher_tuning=True).px4_boot_params == ()
    assert _opts(launcher_tuning=True, boot_params=(("EKF2_TAU_POS", 0.3),)).px4_boot_params == (("EKF2_TAU_POS", 0.3),)
    assert _opts(kind="arducopter").px4_boot_params == ()


@pytest.mark.parametrize("argv, message", [
    (["arducopter", "--boot-param", "EKF2_TAU_VEL=0.1"], "--boot-param: PX4 only"),
    (["px4", "--boot-param", "EKF2_TAU_VEL"], "--boot-param: expected NAME=NUMBER"),
    (["px4", "--boot-param", "EKF2_TAU_VEL=fast"], "--boot-param: expected NAME=NUMBER"),
    (["px4", "--param", "A_NAME_LONGER_THAN_16=1"], "--param: expected NAME=NUMBER (a parameter name of at most 16"),
    (["arducopter", "--floor", "--vehicles", "3"], "--floor: one vehicle alone"),
    (["px4", "--floor", "--newcomer", "0,2"], "--floor: one vehicle alone"),
])
def test_bad_autopilot_parameters_are_one_line_usage_errors(argv, message, capsys):
    assert cli.main(["sitl", *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def _team(t_run, radius_of_t, rate=0.15, n=3, clock_offset_s=100.0):
    """Three vehicles evenly spread on a circle whose radius follows ``radius_of_t``, sampled at ``t_run``
    (vehicle clock = run time + an offset, as SITL tracks have it)."""
    out = {}
    for i in range(n):
        ang = rate * t_run + 2 * np.pi * i / n
        r = radius_of_t(t_run)
        out[i + 1] = {"t_run": t_run, "t_vehicle": t_run + clock_offset_s, "north": r * np.cos(ang), "east": r * np.sin(ang)}
    return out


def test_sitl_reform_time_is_the_time_after_the_last_sample_out_of_bounds():
    t = np.arange(0.0, 60.0, 0.04)
    # 3 m asked at t = 0; the radius closes in from 2.5 m and is within 5 cm from t = 12 s on
    team = _team(t, lambda tt: np.where(tt < 12.0, 2.5 + 0.5 * tt / 12.0 - 0.06 * (tt < 12.0), 3.0))
    k = sitl.reform_time(team, 3.0, 0.15, (0.0, 60.0))
    assert k is not None and abs(k - 12.0) <= 0.05, k
    assert sitl.reform_time(team, 3.0, 0.15, (20.0, 60.0)) == 0.0  # within from the start of the window
    # a vehicle out of its slot at the end: never (the gaps), and a rate off by 0.02 rad/s: never
    late = {**team, 3: {**team[3], "north": np.where(t > 55, team[3]["north"] * 0 + 3.0, team[3]["north"]),
                        "east": np.where(t > 55, 0.0, team[3]["east"])}}
    assert sitl.reform_time(late, 3.0, 0.15, (0.0, 60.0)) is None
    assert sitl.reform_time(_team(t, lambda tt: 3.0 + 0 * tt, rate=0.17), 3.0, 0.15, (0.0, 60.0)) is None


def test_reform_uses_one_definition_of_for_good():
    t = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    assert report.settled_after(t, np.array([False, True, False, True, True]), 0.0, 5.0) == 3.0
    assert report.settled_after(t, np.array([True] * 5), 1.0, 5.0) == 0.0
    assert report.settled_after(t, np.array([True, True, True, True, False]), 0.0, 5.0) is None
    assert report.settled_after(t, np.array([True] * 5), 10.0, 20.0) is None  # no sample in the interval


def test_a_recorder_stall_does_not_move_a_vehicle_in_run_time():
    """Samples that queued while the recorder did not read arrive in a burst; their run times keep their spacing."""
    import numpy as np

    from companion.lab.sitl import destalled

    rng = np.random.default_rng(1)
    t_vehicle = 219.0 + 0.02 * np.arange(2000)  # 50 Hz, the vehicle's own clock
    true_run = t_vehicle - 46.0
    arrival = true_run + 0.004 + rng.uniform(0.0, 0.03, t_vehicle.size)  # the usual lag
    arrival[1000:1014] = arrival[1014]  # a 280 ms stall: fourteen samples at once (CI, speedup 4)
    fixed = destalled(arrival, t_vehicle)
    assert np.max(np.abs(arrival - true_run)) > 0.25
    assert np.max(np.abs(fixed - true_run)) <= 0.035  # within the usual lag
    assert np.all(np.diff(fixed) > 0)


def test_destalled_follows_a_vehicle_clock_that_runs_slow_and_leaves_a_reboot_alone():
    import numpy as np

    from companion.lab.sitl import destalled

    t_vehicle = 0.02 * np.arange(3000)
    arrival = 1.01 * t_vehicle  # the lag (arrival - vehicle time) grows by 1 % of the vehicle time: a slow vehicle clock
    fixed = destalled(arrival, t_vehicle)
    assert np.max(np.abs(fixed - arrival)) <= 0.01 * 2.0 + 1e-9  # the lag moves by at most 1 % of half a window
    rebooted = np.concatenate([t_vehicle[:100], t_vehicle[:100]])
    arr = np.arange(200) * 0.02
    assert np.array_equal(destalled(arr, rebooted), arr)


# -- heights and closest approach -----------------------------------------------------------------


def _line(t, north, east, up):
    """One vehicle's series at run times ``t`` (``up`` a number, an array or None: no "up" at all)."""
    t = np.asarray(t, dtype=float)
    ser = {"t_run": t, "t_vehicle": t + 100.0, "north": np.broadcast_to(np.asarray(north, dtype=float), t.shape).copy(),
           "east": np.broadcast_to(np.asarray(east, dtype=float), t.shape).copy()}
    if up is not None:
        ser["up"] = np.broadcast_to(np.asarray(up, dtype=float), t.shape).copy()
    return ser


def test_closest_approach_finds_the_crossing_and_keeps_3d_and_horizontal_apart():
    """1 flies north at 1 m/s (through the origin at 10 s, 2 m up); 2 flies east through the origin at 10 s,
    1 m higher, sampled at other instants (from 5 to 15 s only); 3 hovers at the height of 1, 0.8 m east of
    where 1 is at 30 s.  Horizontally 1 and 2 meet (0 m at 10 s, 1 m apart vertically); in 3D, 1 and 3
    come closest (0.8 m at 30 s)."""
    t1 = np.arange(0.0, 40.0, 0.02)
    t2 = np.arange(5.013, 15.0, 0.02)
    team = {1: _line(t1, t1 - 10.0, 0.0, 2.0), 2: _line(t2, 0.0, t2 - 10.0, 3.0), 3: _line(t1, 20.0, 0.8, 2.0)}
    c = sitl.closest_approach(team)
    assert c["min_horizontal_pair"] == [1, 2] and c["min_horizontal_m"] == pytest.approx(0.0, abs=1e-6)
    assert c["min_horizontal_t_run_s"] == pytest.approx(10.0) and c["vertical_at_min_horizontal_m"] == pytest.approx(1.0)
    assert c["min_3d_pair"] == [1, 3] and c["min_3d_m"] == pytest.approx(0.8) and c["min_3d_t_run_s"] == pytest.approx(30.0)
    pairs = {tuple(p["pair"]): p for p in c["pairs"]}
    assert set(pairs) == {(1, 2), (1, 3), (2, 3)}
    assert pairs[(1, 2)]["instants"] == 99  # 5.1 ... 14.9 s: where both have samples, never extrapolated
    assert pairs[(1, 2)]["min_3d_m"] == pytest.approx(1.0) and pairs[(1, 2)]["min_3d_t_run_s"] == pytest.approx(10.0)
    assert pairs[(2, 3)]["min_horizontal_m"] == pytest.approx(20.0) and pairs[(2, 3)]["min_horizontal_t_run_s"] == pytest.approx(10.8)
    # a window that leaves out 30 s: 1 and 2 are the closest in 3D too
    w = sitl.closest_approach(team, window=(0.0, 20.0))
    assert w["min_3d_pair"] == [1, 2] and w["min_3d_m"] == pytest.approx(1.0) and w["min_3d_t_run_s"] == pytest.approx(10.0)
    coarse = sitl.closest_approach(team, step_s=0.5)
    assert coarse["pairs"][0]["instants"] == 19  # 5.5 ... 14.5 s


def test_closest_approach_does_not_interpolate_across_a_gap_longer_than_a_second():
    """2 passes through 1 (at the origin) at 10 s; with its samples missing for 2 s about then, the crossing
    is not made up: the closest is where the samples are, 1 m off.  A gap of 0.8 s is bridged."""
    t = np.arange(0.0, 20.0, 0.02)
    gap = t[(t < 9.0 - 1e-9) | (t > 11.0 - 1e-9)]
    short = t[(t < 9.6 - 1e-9) | (t > 10.4 - 1e-9)]
    c = sitl.closest_approach({1: _line(t, 0.0, 0.0, 2.0), 2: _line(gap, 0.0, gap - 10.0, 2.0)})
    assert c["min_horizontal_m"] == pytest.approx(1.0, abs=0.03) and c["min_3d_m"] == pytest.approx(1.0, abs=0.03)
    assert not 9.0 < c["min_3d_t_run_s"] < 11.0
    assert c["pairs"][0]["instants"] == 200 - 20  # 9.0 ... 10.9 s, between its samples at 8.98 and 11.0 s, are left out
    # the same gap in the other vehicle's samples (1 is the one moving now)
    c = sitl.closest_approach({1: _line(gap, 0.0, gap - 10.0, 2.0), 2: _line(t, 0.0, 0.0, 2.0)})
    assert c["min_horizontal_m"] == pytest.approx(1.0, abs=0.03)
    bridged = sitl.closest_approach({1: _line(t, 0.0, 0.0, 2.0), 2: _line(short, 0.0, short - 10.0, 2.0)})
    assert bridged["min_3d_m"] == pytest.approx(0.0, abs=1e-6) and bridged["min_3d_t_run_s"] == pytest.approx(10.0)


def test_closest_approach_skips_a_nan_height_for_3d_only():
    """2 passes over 1 (1 m higher) at 10 s, its height unknown (NaN) from 9.5 to 10.5 s: the horizontal
    minimum is still there (0 m at 10 s, the vertical then unknown); the 3D one is where both heights are
    known (0.6 m along, 1 m up).  A vehicle with no heights at all has no 3D distance."""
    t = np.arange(0.0, 20.0, 0.02)
    up2 = np.where((t > 9.5 - 1e-9) & (t < 10.5 + 1e-9), np.nan, 3.0)
    c = sitl.closest_approach({1: _line(t, 0.0, 0.0, 2.0), 2: _line(t, 0.0, t - 10.0, up2)})
    assert c["min_horizontal_m"] == pytest.approx(0.0, abs=1e-6) and c["min_horizontal_t_run_s"] == pytest.approx(10.0)
    assert np.isnan(c["vertical_at_min_horizontal_m"])
    assert c["min_3d_m"] == pytest.approx(np.hypot(0.6, 1.0), abs=1e-6)
    assert min(abs(c["min_3d_t_run_s"] - 9.4), abs(c["min_3d_t_run_s"] - 10.6)) < 1e-6
    none = sitl.closest_approach({1: _line(t, 0.0, 0.0, None), 2: _line(t, 0.0, t - 10.0, 3.0)})
    assert none["min_3d_pair"] is None and np.isnan(none["min_3d_m"]) and np.isnan(none["min_3d_t_run_s"])
    assert none["min_horizontal_pair"] == [1, 2] and none["min_horizontal_m"] == pytest.approx(0.0, abs=1e-6)
    assert sitl.closest_approach({1: _line(t, 0.0, 0.0, 2.0)})["pairs"] == []  # one vehicle: no pair


def _recorded_run(kind: str = "arducopter") -> sitl.SitlRun:
    """A SitlRun as the judge's links leave it, without starting anything: two vehicles, homes at HOME_ALT_M."""
    from companion.geo import GeoPoint

    run = sitl.SitlRun.__new__(sitl.SitlRun)
    run.opts = _opts(kind=kind)
    run.sysids = [1, 2]
    run.target = GeoPoint(47.397742, 8.545594, sitl.HOME_ALT_M)
    run.homes = {1: run.target.offset(2.0, 0.0), 2: run.target.offset(-2.0, 0.0)}
    run.tracks = {s: sitl.Track() for s in run.sysids}
    run.t_engaged_wall = 0.0
    return run


def test_the_judge_records_heights_above_each_vehicles_home():
    """Truth: the simulator's altitude less the home's (NaN from SIMSTATE, which has none); the EKF:
    GLOBAL_POSITION_INT's relative altitude."""
    from companion.link.codec import GlobalPosition, TrueState

    run = _recorded_run()
    run._on_message(1, GlobalPosition(1, 5000, 47.3977, 8.5456, 2.05, 0.1, 0.2))
    run._on_message(1, TrueState(1, None, 47.3977, 8.5456, 0.1, 0.2, sitl.HOME_ALT_M + 2.1))
    run._on_message(2, GlobalPosition(2, 5000, 47.3977, 8.5456, 1.95, 0.0, 0.0))
    run._on_message(2, TrueState(2, None, 47.3977, 8.5456))
    assert run.tracks[1].ekf[-1][6] == 2.05 and run.tracks[1].truth[-1][6] == pytest.approx(2.1)
    assert run.tracks[2].ekf[-1][6] == 1.95 and math.isnan(run.tracks[2].truth[-1][6])
    assert run.series(1, "truth")["up"] == pytest.approx([2.1]) and run.series(1, "ekf")["up"] == pytest.approx([2.05])
    assert " h 2.10 " in run.progress_line(0.0) and " h  nan " in run.progress_line(0.0)


def test_tracks_csv_round_trip_keeps_the_heights(tmp_path):
    run = _recorded_run()
    for k in range(20):
        w = 0.02 * k
        run.tracks[1].truth.append((w, 100.0 + w, 2.0 + w, 0.5, 1.0, 0.0, 2.0 + 0.01 * k))
        run.tracks[1].ekf.append((w, 100.0 + w, 2.0 + w, 0.5, 1.0, 0.0, 1.98))
        run.tracks[2].truth.append((w, 200.0 + w, -2.0, -w, math.nan, math.nan, math.nan))  # a source without altitude
        run.tracks[2].ekf.append((w, 200.0 + w, -2.0, -w, 0.0, -1.0, 2.02))
    path = tmp_path / "tracks.csv"
    run.write_tracks(path)
    assert path.read_text().splitlines()[0] == "source,sysid,t_run_s,t_vehicle_s,north_m,east_m,vn_m_s,ve_m_s,up_m"
    back = sitl.load_tracks(path)
    for source in ("truth", "ekf"):
        for s in run.sysids:
            ser = run.series(s, source)
            for key in ("t_vehicle", "north", "east", "vn", "ve", "up"):
                np.testing.assert_allclose(back[source][s][key], ser[key], atol=1e-4, err_msg=f"{source} {s} {key}")
    assert back["truth"][1]["up"][-1] == pytest.approx(2.19) and np.isnan(back["truth"][2]["up"]).all()


def test_a_tracks_csv_without_up_m_loads_with_nan_heights(tmp_path):
    path = tmp_path / "tracks.csv"
    path.write_text("source,sysid,t_run_s,t_vehicle_s,north_m,east_m,vn_m_s,ve_m_s\n"
                    "truth,1,0.0000,100.0000,2.0000,0.0000,nan,nan\n"
                    "truth,1,0.0200,100.0200,2.0000,0.0030,nan,nan\n"
                    "ekf,1,0.0000,100.0000,1.9900,0.0000,0.0000,0.1500\n")
    back = sitl.load_tracks(path)
    assert back["truth"][1]["north"] == pytest.approx([2.0, 2.0]) and back["ekf"][1]["ve"] == pytest.approx([0.15])
    assert np.isnan(back["truth"][1]["up"]).all() and back["truth"][1]["up"].shape == (2,)
    assert np.isnan(back["ekf"][1]["up"]).all()
    c = sitl.closest_approach(back["truth"])
    assert c["pairs"] == []


def test_true_state_altitude_from_sim_state_and_hil_state_quaternion():
    """SIM_STATE (ArduPilot SITL: degE7 in lat_int/lon_int, and in its float lat/lon too; alt in metres),
    HIL_STATE_QUATERNION (alt in mm) and SIMSTATE (no altitude: None), as the judge's codec decodes them."""
    from pymavlink.dialects.v20 import ardupilotmega

    from companion.link.codec import Codec, TrueState

    mav = ardupilotmega.MAVLink(None, srcSystem=3, srcComponent=1)
    frames = [
        mav.sim_state_encode(1, 0, 0, 0, 0, 0, 0, 0, 0, -9.8, 0, 0, 0, 473977408.0, 85455936.0, 490.25, 0, 0, 0.5, -0.25, 0.0,
                             473977420, 85455940).pack(mav),
        mav.hil_state_quaternion_encode(123456789, [1, 0, 0, 0], 0, 0, 0, 473977421, 85455941, 490125, 50, -25, 0, 0, 0, 0, 0, 0).pack(mav),
        mav.simstate_encode(0, 0, 0, 0, 0, -9.8, 0, 0, 0, 473977422, 85455942).pack(mav),
        # SIM_STATE without its extensions (lat_int/lon_int 0): the floats, degE7 as ArduPilot fills them
        mav.sim_state_encode(1, 0, 0, 0, 0, 0, 0, 0, 0, -9.8, 0, 0, 0, 473977408.0, 85455936.0, float("nan"), 0, 0, 0, 0, 0,
                             0, 0).pack(mav),
    ]
    got = Codec(255, 190, dialect="ardupilotmega").decode(b"".join(frames))
    assert all(isinstance(m, TrueState) for m in got) and len(got) == 4
    sim, hil, simstate, bare = got
    assert (sim.sysid, sim.time_usec, sim.lat_deg, sim.lon_deg) == (3, None, 47.397742, 8.545594)
    assert sim.alt_m == 490.25 and (sim.vn_m_s, sim.ve_m_s) == (0.5, -0.25)
    assert (hil.time_usec, hil.lat_deg, hil.alt_m, hil.vn_m_s, hil.ve_m_s) == (123456789, 47.3977421, 490.125, 0.5, -0.25)
    assert (simstate.lat_deg, simstate.lon_deg, simstate.alt_m, simstate.vn_m_s) == (47.3977422, 8.5455942, None, None)
    assert bare.lat_deg == pytest.approx(47.397742, abs=4e-6) and bare.alt_m is None  # float32: 32e-7 degrees


def test_the_pilots_sticks_and_a_newcomer_are_parsed_or_refused_by_name():
    ev = sitl.Event.parse("104:rc:1:1500,1420,1500,1500")
    assert (ev.action, ev.sysid, ev.rc_pwm()) == ("rc", 1, (1500, 1420, 1500, 1500))
    assert sitl.Event.parse("110:rc:1:0").rc_pwm() == (0,)  # back to the radio
    for bad in ("1:rc:1:1500,1500", "1:rc:1:900,1500,1500,1500", "1:rc:1:a,b,c,d", "1:rc:1"):
        with pytest.raises(ValueError, match="rc"):
            sitl.Event.parse(bad)
    with pytest.raises(SystemExit):  # argparse's usage error: not NORTH,EAST
        cli.main(["sitl", "arducopter", "--newcomer", "2"])


def test_a_parameter_event_is_parsed_or_refused_by_name():
    ev = sitl.Event.parse("65:param:1:SIM_GPS1_GLTCH_X=2.7e-5")
    assert (ev.action, ev.sysid, ev.param()) == ("param", 1, ("SIM_GPS1_GLTCH_X", 2.7e-5))
    for bad in ("1:param:1:SIM_GPS1_GLTCH_X", "1:param:1:=3", "1:param:1:X=nan", "1:param:1:X=abc", "1:param:1:A_NAME_OF_17_CHARS=1"):
        with pytest.raises(ValueError, match="param"):
            sitl.Event.parse(bad)
