"""The systemd units: systemd-analyze verify passes, the companion's exposure is <= 2.5, the issue's settings are there."""

import re
import subprocess

import pytest

from tests import systemd_units as su

pytestmark = pytest.mark.skipif(not su.available(), reason="systemd-analyze not installed (package systemd)")

COMPANION = su.UNITS / "companion@.service"


def settings(unit) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in unit.read_text().splitlines():
        if re.match(r"^[A-Za-z]+=", line):
            key, _, value = line.partition("=")
            out.setdefault(key, []).append(value)
    return out


@pytest.mark.parametrize("name", ["companion@.service", "sim-vehicle@.service"])
def test_unit_verifies(name):
    c = su.check(su.UNITS / name)
    assert c.verify_problems == []


def test_companion_exposure_within_target():
    c = su.check(COMPANION)
    print(f"\nsystemd-analyze security companion@1.service: exposure {c.exposure}")
    assert c.exposure <= su.EXPOSURE_TARGET


def test_companion_unit_has_the_required_settings():
    s = settings(COMPANION)
    for key, value in {
        "Type": "notify", "Restart": "on-failure", "User": "companion", "SupplementaryGroups": "dialout",
        "NoNewPrivileges": "yes", "ProtectSystem": "strict", "ProtectHome": "yes", "PrivateTmp": "yes",
        "CapabilityBoundingSet": "", "SystemCallFilter": "@system-service",
    }.items():
        assert value in s.get(key, []), (key, s.get(key))
    assert float(s["WatchdogSec"][0]) > 0
    assert s["RestrictAddressFamilies"] == ["AF_INET AF_INET6 AF_UNIX"]  # AF_UNIX: the notify socket
    assert "--config /etc/companion/companion.yaml" in s["ExecStart"][0] and "--sysid %i" in s["ExecStart"][0]


def test_verify_would_catch_a_mistake(tmp_path):
    """The check is not vacuous: a misspelt key in a copy of the unit is reported."""
    bad = tmp_path / "src"
    bad.mkdir()
    (bad / "companion@.service").write_text(COMPANION.read_text().replace("WatchdogSec=", "WatchdogSecs="))
    assert any("WatchdogSecs" in line for line in su.check(bad / "companion@.service").verify_problems)


def test_sysusers_snippet_creates_the_user(tmp_path):
    root = tmp_path / "root"
    (root / "etc").mkdir(parents=True)
    (root / "etc" / "group").write_text("dialout:x:20:\n")
    for f in ("passwd", "shadow", "gshadow"):
        (root / "etc" / f).write_text("")
    r = subprocess.run(["systemd-sysusers", f"--root={root}", "--dry-run", str(su.UNITS / "companion.sysusers.conf")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "Creating user 'companion'" in r.stdout + r.stderr
