"""The vehicle's own estimate in doubt (companion.control.estimate), and what a teammate in doubt is to the cells."""

from __future__ import annotations

import math

import pytest

from companion.control import separation
from companion.control.estimate import EKF_GPS_GLITCHING, EstimateHealth, EstimatorReport, report_problem
from companion.control.settings import EstimateSettings, Mission, SeparationSettings, TeammateReport
from companion.link import codec

OK_FLAGS = 831  # ArduCopter SITL's EKF, flying on GPS


def test_a_report_is_in_doubt_for_a_large_innovation_missing_position_or_bad_flags():
    st = EstimateSettings()
    assert report_problem(EstimatorReport(OK_FLAGS, 0.01), st) is None
    assert "innovation 0.72" in report_problem(EstimatorReport(OK_FLAGS, 0.72), st)
    assert "innovation nan" in report_problem(EstimatorReport(OK_FLAGS, math.nan), st)
    assert "no horizontal position" in report_problem(EstimatorReport(OK_FLAGS & ~16, 0.01), st)
    assert "GPS glitching" in report_problem(EstimatorReport(OK_FLAGS | EKF_GPS_GLITCHING, 0.01), st)


def test_the_doubt_lasts_until_nothing_was_wrong_for_clear_after_s_and_is_counted_once():
    h = EstimateHealth(EstimateSettings(clear_after_s=8.0))
    assert not h.in_doubt(10.0) and h.changed(10.0) is None
    h.on_report(10.0, EstimatorReport(OK_FLAGS, 0.7))
    h.on_report(10.2, EstimatorReport(OK_FLAGS, 0.5))
    assert h.in_doubt(10.2) and h.changed(10.2) is True and h.doubts == 1
    h.on_report(11.0, EstimatorReport(OK_FLAGS, 0.01))  # good again, but not for long enough
    assert h.in_doubt(18.1) and h.changed(18.1) is None
    assert not h.in_doubt(18.21) and h.changed(18.21) is False


def test_a_position_the_velocities_do_not_explain_is_a_jump_and_a_smooth_one_is_not():
    h = EstimateHealth(EstimateSettings(max_position_jump_m=0.5))
    assert h.on_position(1.00, 0.0, 0.0, 1.0, 0.0) is None
    assert h.on_position(1.02, 0.02, 0.0, 1.0, 0.0) is None  # 1 m/s for 20 ms
    assert "jumped 0.60 m" in h.on_position(1.04, 0.64, 0.0, 1.0, 0.0)
    assert h.in_doubt(1.04)
    h2 = EstimateHealth(EstimateSettings())
    h2.on_position(1.0, 0.0, 0.0, 0.0, 0.0)
    assert h2.on_position(3.0, 5.0, 0.0, 0.0, 0.0) is None  # after a gap of 2 s: nothing to compare with
    h2.restart()
    assert h2.on_position(3.02, 9.0, 0.0, 0.0, 0.0) is None  # after a reboot neither


def test_the_layer_is_ramped_up_while_in_doubt_and_encircling_and_back_down_after():
    h = EstimateHealth(EstimateSettings(doubt_layer_m=3.0, layer_rate_m_s=1.0, clear_after_s=1.0))
    h.on_report(0.0, EstimatorReport(OK_FLAGS, 0.9))
    heights = [h.step_layer(0.1 * k, 0.1, True) for k in range(1, 6)]
    assert heights == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5])
    assert h.step_layer(0.6, 0.1, False) == pytest.approx(0.4)  # not encircling: back down
    for k in range(7, 40):
        h.step_layer(0.1 * k, 0.1, True)
    assert h.layer_up_m == 0.0  # cleared at 1 s: down again, never below the circle


def _doubtful(up_m: float, in_formation: bool = True) -> TeammateReport:
    return TeammateReport(2, math.radians(30.0), 0.15, 2.0, 10.0, in_formation=in_formation, up_m=up_m, in_doubt=True)


def test_a_teammate_in_doubt_is_an_obstacle_only_in_the_layer_even_in_the_formation():
    sep = SeparationSettings()
    assert separation.in_layer(2.0, _doubtful(2.0), 10.0, sep, 1.0)
    assert not separation.in_layer(2.0, _doubtful(5.0), 10.0, sep, 1.0)  # 3 m above: flown under
    healthy = TeammateReport(2, 0.5, 0.15, 2.0, 10.0, up_m=5.0)
    assert separation.in_layer(2.0, healthy, 10.0, sep, 1.0)  # in the formation and healthy: at every height


def test_a_teammate_in_doubt_is_kept_doubt_margin_farther_off_and_gives_no_way():
    mission, sep = Mission(), SeparationSettings(doubt_margin_m=2.0)
    healthy = TeammateReport(2, math.radians(60.0), 0.15, 2.0, 10.0, up_m=2.0)
    doubtful = TeammateReport(2, math.radians(60.0), 0.15, 2.0, 10.0, up_m=2.0, in_doubt=True)
    c_ok = separation.cell(1, 0.0, 2.0, 0.15, [healthy], 10.0, mission, sep, 1.0)
    c_doubt = separation.cell(1, 0.0, 2.0, 0.15, [doubtful], 10.0, mission, sep, 1.0)
    d = c_ok.distance_m[0]
    d_c = separation.cell_distance_m(mission, sep)
    assert c_ok.room_m[0] == pytest.approx(0.5 * (d - d_c))  # shared
    assert c_doubt.room_m[0] == pytest.approx(d - d_c - 2.0)  # all of it, less the margin
    assert c_doubt.rate_rad_s[0] == 0.0  # the half-plane does not turn with it
    skipped = TeammateReport(2, math.radians(60.0), 0.15, 2.0, 10.0, up_m=5.0, in_doubt=True, obstacle=False)
    assert separation.cell(1, 0.0, 2.0, 0.15, [skipped], 10.0, mission, sep, 1.0) is None  # above: only spaced around


def test_the_doubt_travels_in_the_share_flags():
    tx, rx = codec.Codec(1, 191), codec.Codec(2, 191)
    for doubt in (False, True):
        (share,) = rx.decode(tx.team_share("encircle", 10**6, 1.0, 0.15, 2.0, up_m=5.0, in_doubt=doubt))
        assert share.in_doubt is doubt and share.in_formation
