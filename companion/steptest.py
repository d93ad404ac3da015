"""``companion steptest``: a mission strategy of the engagement that steps the setpoint, for ``identify``.

Engaged as for encircling (``companion.engagement``), the daemon holds for ``before_s``, steps
the setpoint by ``step_m`` on each axis in turn (``both``: north, then east with north staying
where it is), records ``after_s`` after each, and ends; the daemon then hands the vehicle back to
its hold mode.  One flight, one tlog (the daemon's: setpoints as sent, stamped with the vehicle
clock, and positions as received), which ``companion identify PATH.tlog`` fits.  (A second run
would have to take the vehicle back from the hold mode the first left it in, which ArduCopter's
LOITER rightly forbids: the daemon reads it as the pilot's mode.)

It sends position-only steps whatever interface the config flies: what identify fits is the
response to a position step.  It never loads the control core.  A step test that cannot go on
(hands off) ends the run instead of waiting for a signal.
"""

from __future__ import annotations

import logging

from companion.engagement import Engagement, Outcome, Phase

log = logging.getLogger(__name__)

AXES = {"north": ("north",), "east": ("east",), "both": ("north", "east")}  # what ``axis`` steps, in order


class StepTestMission:
    name = "step test"
    ends_on_hands_off = True

    def __init__(self, axis: str, step_m: float, before_s: float = 3.0, after_s: float = 15.0) -> None:
        if axis not in AXES:
            raise ValueError(f"axis must be one of {', '.join(AXES)}, got {axis!r}")
        self.axis, self.step_m, self.before_s, self.after_s = axis, step_m, before_s, after_s
        self.steps_done: list[str] = []  # the axes stepped and recorded for after_s, in order
        self.done = False

    def interface(self, eng: Engagement) -> str:
        return "position"

    def prepare(self, eng: Engagement) -> None:
        pass  # nothing to load: no control core

    async def _hold_for(self, eng: Engagement, duration_s: float) -> bool:
        """Wait ``duration_s`` of vehicle time; False if the vehicle left the control mode first."""
        s = eng.session
        t0 = s.vehicle_time_known_s()
        await s.until(lambda: s.vehicle_time_known_s() - t0 >= duration_s or not s.in_control_mode())
        return s.in_control_mode()

    async def fly(self, eng: Engagement) -> Outcome:
        axes, loop, s = AXES[self.axis], eng.loop, eng.session
        eng.set_phase(Phase.STEP_TEST, f"{self.step_m:+g} m on {' then '.join(axes)} after {self.before_s:g} s, {self.after_s:g} s each")
        assert loop.setpoint is not None
        if not await self._hold_for(eng, self.before_s):
            return Outcome.OVERRIDDEN
        for axis in axes:
            n, e, d = loop.setpoint  # the previous step stays where it is
            loop.setpoint = (n + self.step_m, e, d) if axis == "north" else (n, e + self.step_m, d)
            log.info("step: setpoint %s %+g m at vehicle time %.2f s", axis, self.step_m, s.vehicle_time_s)
            if not await self._hold_for(eng, self.after_s):
                return Outcome.OVERRIDDEN
            self.steps_done.append(axis)
        log.info("step test complete: %s recorded", ", ".join(self.steps_done))
        self.done = True
        return Outcome.DONE
