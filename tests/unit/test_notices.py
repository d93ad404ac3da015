"""What the GCS link's ground station is told unasked (``companion.operator.Notices``): one STATUSTEXT per
phase change or refusal, with its severity, and a rate limit that folds a flapping phase into its newest."""

from __future__ import annotations

from companion.engagement import Phase
from companion.link.codec import M
from companion.operator import Notice, Notices


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_each_phase_change_is_one_notice_with_its_phases_severity():
    n = Notices(Clock())
    assert n.phase(None, Phase.PRESTREAM) == [Notice(M.MAV_SEVERITY_INFO, "phase prestream")]
    assert n.phase(Phase.ARM, Phase.CLIMB, "to 2 m") == [Notice(M.MAV_SEVERITY_INFO, "phase arm -> climb: to 2 m")]
    assert n.phase(Phase.CLIMB, Phase.ENCIRCLE) == [Notice(M.MAV_SEVERITY_NOTICE, "phase climb -> encircle")]
    (pilot,) = n.phase(Phase.ENCIRCLE, Phase.PILOT, "vehicle left OFFBOARD (POSCTL): not fighting the pilot, hands off")
    assert pilot.severity == M.MAV_SEVERITY_WARNING and pilot.text.startswith("phase encircle -> pilot: vehicle left OFFBOARD")
    assert n.phase(Phase.ENCIRCLE, Phase.TELEMETRY_LOST)[0].severity == M.MAV_SEVERITY_WARNING
    assert n.phase(Phase.ENCIRCLE, Phase.STOPPING)[0].severity == M.MAV_SEVERITY_NOTICE
    assert n.refusal("refused: radius: 100 m is outside mission.limits [1, 30] m") == [
        Notice(M.MAV_SEVERITY_WARNING, "refused: radius: 100 m is outside mission.limits [1, 30] m")]
    assert n.due() == [] and not n.withheld


def test_a_normal_start_is_said_in_full():
    n = Notices(Clock())
    steps = [None, Phase.WAIT_VEHICLE, Phase.WAIT_POSITION, Phase.WAIT_ORIGIN, Phase.PRESTREAM, Phase.REQUEST_MODE, Phase.ARM,
             Phase.CLIMB, Phase.ENCIRCLE]
    said = [x for old, new in zip(steps, steps[1:]) for x in n.phase(old, new)]  # all in the same instant
    assert len(said) == len(steps) - 1 and not n.withheld


def test_a_flapping_phase_is_folded_into_its_newest_and_said_when_the_limit_allows():
    clock = Clock()
    n = Notices(clock, burst=3, refill_s=2.0)
    said = []
    for k in range(20):  # 20 changes in 1 s
        said += n.phase(Phase.PILOT if k % 2 else Phase.PRESTREAM, Phase.PRESTREAM if k % 2 else Phase.PILOT, f"#{k}")
        clock.t += 0.05
    assert len(said) == 3 and n.due() == []
    assert n.withheld["phase"] == 16  # folded: 17 not said, the newest of them still to come
    clock.t += 2.0
    (late,) = n.due()
    assert late == Notice(M.MAV_SEVERITY_INFO, "phase prestream: #19 (16 earlier changes not shown)")
    assert n.due() == []
    clock.t += 10.0
    assert n.phase(Phase.PRESTREAM, Phase.REQUEST_MODE) == [Notice(M.MAV_SEVERITY_INFO, "phase prestream -> request_mode")]


def test_refusals_beyond_the_limit_are_dropped_and_counted():
    clock = Clock()
    n = Notices(clock, burst=2, refill_s=5.0)
    said = [x for k in range(5) for x in n.refusal(f"refused: #{k}")]
    assert [x.text for x in said] == ["refused: #0", "refused: #1"] and n.withheld["refusal"] == 3
    clock.t += 5.0
    assert n.refusal("refused: #5") == [Notice(M.MAV_SEVERITY_WARNING, "refused: #5")]
