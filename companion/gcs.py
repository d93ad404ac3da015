"""The GCS link: a ground station's own link to this companion (``gcs.url``; none without it).

What comes in goes to the mission desk (``companion.operator.MissionDesk``: parameters, orbit and
follow commands, FTP requests NAK'd), what it answers goes back on this link; anything else is
counted (``gcs_ignored``).  Unasked, the link carries this component's HEARTBEAT (so a ground
station sees it) and the message panel's notices as STATUSTEXT: each phase change and each
refusal the ground station did not ask for, rate-limited (``companion.operator.Notices``) and
said only while a ground station is there to read them (the link connected).  A ground station
heard for the first time is told the phase as it is.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Callable

from companion.clock import Clock
from companion.engagement import Phase
from companion.link.codec import M, Codec
from companion.link.transport import Link, make_link
from companion.operator import MissionDesk, Notice, Notices

log = logging.getLogger("companion.daemon")  # the daemon's log lines, as they were before this module


class GroundStationLink:
    """The GCS link's codec, link and notices; the daemon opens it, beats it and closes it."""

    def __init__(self, url: str | None, cd: Codec, desk: MissionDesk, phase: Callable[[], Phase], clock: Clock,
                 stats: Counter[str]) -> None:
        self.url = url
        self.codec = cd
        self.desk = desk
        self.phase = phase
        self.stats = stats
        self.link: Link | None = None  # made on open (a test bench gives its own)
        self.notices = Notices(clock.now)
        self._heard = False

    async def open(self) -> None:
        assert self.url is not None  # opened only when configured
        if self.link is None:
            self.link = make_link(self.url, self.on_data)
        await self.link.open()

    def close(self) -> None:
        if self.link is not None:
            self.link.close()

    def on_data(self, data: bytes, stream: bool) -> None:
        msgs = self.codec.decode_stream(data) if stream else self.codec.decode(data)
        if msgs and not self._heard:  # a ground station heard for the first time: where the companion is now
            self._heard = True
            log.info("ground station heard on the GCS link")
            self._tell(self.notices.phase(None, self.phase()))
        for msg in msgs:
            if not self.desk.on_message(msg, self.codec, self.send, gcs_link=True):
                self.stats["gcs_ignored"] += 1

    def send(self, frame: bytes) -> None:
        if self.link is not None:
            self.link.send(frame)

    def heartbeat(self) -> None:
        """This component's HEARTBEAT, when a ground station can hear it, and a phase change the rate limit folded."""
        if self.link is not None and self.link.connected:
            self.link.send(self.codec.heartbeat(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE))
            self._tell(self.notices.due())

    def on_phase(self, old: Phase, new: Phase, why: str) -> None:
        self._tell(self.notices.phase(old, new, why))

    def on_refusal(self, text: str) -> None:
        self._tell(self.notices.refusal(text))

    def _tell(self, notices: list[Notice]) -> None:
        """Notices as STATUSTEXT, when a ground station is there to read them."""
        if not notices or self.link is None or not self.link.connected:
            return
        for n in notices:
            for frame in self.codec.statustexts(n.text, n.severity):
                self.link.send(frame)
            self.stats["gcs_notices"] += 1
