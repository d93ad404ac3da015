"""What ``companion sitl`` gives the autopilots at boot (no SITL needed): the companion's PX4 SIH
estimator settings by default, nothing of it with ``--stock`` or ``--launcher-tuning``, and the
usage errors of ``--boot-param``."""

from __future__ import annotations

from pathlib import Path

import pytest

from companion import cli
from companion.lab import sitl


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
