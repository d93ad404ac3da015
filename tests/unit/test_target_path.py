"""The beacon's scripted target paths (companion.lab.beacon.TargetPath): pure, reused by the lab's judges."""

import math

import pytest

from companion.lab.beacon import TargetFix, TargetPath


def numeric_derivatives(path: TargetPath, t: float, h: float = 1e-5) -> tuple[float, float, float, float]:
    a, b = path.at(t - h), path.at(t + h)
    return ((b.north_m - a.north_m) / (2 * h), (b.east_m - a.east_m) / (2 * h),
            (b.vn_m_s - a.vn_m_s) / (2 * h), (b.ve_m_s - a.ve_m_s) / (2 * h))


@pytest.mark.parametrize("spec", ["fixed", "line:1.5,-0.5", "circle:8,0.3", "circle:3,-1.2"])
def test_velocity_and_acceleration_are_the_positions_derivatives(spec):
    path = TargetPath.parse(spec, (5.0, -3.0))
    for t in (0.0, 0.7, 12.3):
        fix = path.at(t)
        vn, ve, an, ae = numeric_derivatives(path, t)
        assert (fix.vn_m_s, fix.ve_m_s, fix.an_m_s2, fix.ae_m_s2) == pytest.approx((vn, ve, an, ae), abs=1e-6)


def test_the_paths_start_and_where_they_go():
    assert TargetPath.parse("fixed", (5.0, -3.0)).at(99.0) == TargetFix(5.0, -3.0, 0.0, 0.0, 0.0, 0.0)
    assert TargetPath.parse("line:1.5,-0.5", (5.0, -3.0)).at(2.0) == TargetFix(8.0, -4.0, 1.5, -0.5, 0.0, 0.0)
    circle = TargetPath.parse("circle:8,0.3", (5.0, -3.0))
    assert circle.at(0.0)[:2] == pytest.approx((13.0, -3.0))  # due north of the centre (the start)
    # positive rate: clockwise seen from above, the polar angle atan2(east, north) about the centre grows
    angles = [math.atan2(f.east_m + 3.0, f.north_m - 5.0) for f in (circle.at(t) for t in (0.0, 1.0, 2.0))]
    assert angles == pytest.approx([0.0, 0.3, 0.6])
    assert all(math.hypot(f.north_m - 5.0, f.east_m + 3.0) == pytest.approx(8.0) for f in map(circle.at, (0.0, 3.3, 17.0)))


@pytest.mark.parametrize("spec, message", [
    ("zigzag", "expected fixed, line:VN,VE or circle"), ("line:1", "expected line:VN,VE"), ("line:1,x", "expected line:VN,VE"),
    ("circle:5,nan", "expected circle:RADIUS_M,RATE_RAD_S"), ("circle:0,0.1", "radius > 0"), ("circle:-2,0.1", "radius > 0"),
])
def test_a_bad_path_says_what_was_expected(spec, message):
    with pytest.raises(ValueError, match=message):
        TargetPath.parse(spec)


@pytest.mark.parametrize("path", [TargetPath(), TargetPath("line", 1.5, -2.25, vn_m_s=0.15, ve_m_s=0.2598),
                                  TargetPath("circle", -3.0, 4.0, radius_m=5.0, rate_rad_s=-0.06)])
def test_the_flags_of_a_path_parse_back_to_it(path):
    """What ``companion swarm`` starts the beacon with (TargetPath.flags) is the scenario's path."""
    spec, start = path.flags()[1], path.flags()[2].removeprefix("--start=")
    assert TargetPath.parse(spec, tuple(float(x) for x in start.split(","))) == path
