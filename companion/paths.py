"""Where things are on disk, for the CLI's defaults (light: the daemon's parser needs them)."""

from __future__ import annotations

import os
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent  # the checkout (configs/, ../shared/ beside it)
DEFAULT_CONFIG = REPO / "configs" / "companion.yaml"
# The real SITLs (companion sitl): ../shared/autopilots beside the checkout, or $ENCIRCLE_AUTOPILOTS.
DEFAULT_AUTOPILOTS = Path(os.environ.get("ENCIRCLE_AUTOPILOTS") or REPO.parent / "shared" / "autopilots")
SITL_KINDS = ("arducopter", "px4")
