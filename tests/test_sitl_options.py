"""``companion sitl`` without a SITL: what it gives the autopilots at boot (the companion's PX4 SIH
estimator settings by default, nothing of it with ``--stock`` or ``--launcher-tuning``), the usage
errors of ``--boot-param``, and its time to re-form (``report.settled_after``, the lab's one
definition of "for good", on SITL-like samples)."""

from __future__ import annotations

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
