"""Kinematics: round trips for both branches, the zenith and the 5 degree elevation."""
import math

import numpy as np
import pytest

from twin.errors import RigTwinError
from twin.planner.kinematics import (angles_from_direction, arm_solutions, carriage_gap_ok, check_directions,
                             config_solutions, direction_from_angles, direction_from_arm_joints)

# directions are unit vectors built from double-precision trig: round trips hold to ~1e-15;
# 1e-12 leaves room for the branch-1 (pi - el) subtraction.
TOL = 1e-12


def random_directions(rng, n, min_el=0.0):
    az = rng.uniform(-math.pi, math.pi, n)
    el = np.arcsin(rng.uniform(math.sin(min_el), 1.0, n))
    return direction_from_angles(az, el)


def test_angles_round_trip(rng):
    d = random_directions(rng, 500)
    az, el = angles_from_direction(d)
    assert np.allclose(direction_from_angles(az, el), d, atol=TOL)


@pytest.mark.parametrize("el_deg", [5.0, 5.0 + 1e-9, 30.0, 89.999, 90.0])
def test_both_branches_round_trip(rig, rng, el_deg):
    lo, hi = rig.lower, rig.upper
    for az in rng.uniform(-math.pi, math.pi, 20):
        d = direction_from_angles(az, math.radians(el_deg))
        sol = arm_solutions(d, lo[0], hi[0], lo[1], hi[1])
        assert len(sol) >= 2
        if el_deg < 90:
            assert {0, 1} <= set(sol[:, 2].astype(int))
        for phi, alpha, _ in sol:
            assert lo[0] <= phi <= hi[0] and lo[1] <= alpha <= hi[1]
            assert np.allclose(direction_from_arm_joints(phi, alpha), d, atol=TOL)


def test_zenith_rail_is_free(rig):
    sol = arm_solutions([0, 0, 1.0], rig.lower[0], rig.upper[0], rig.lower[1], rig.upper[1])
    assert len(np.unique(np.round(sol[:, 0] % (2 * math.pi), 9))) == 24  # every 15 deg
    assert np.allclose(sol[:, 1], math.pi / 2)
    for phi, alpha, _ in sol:
        assert np.allclose(direction_from_arm_joints(phi, alpha), [0, 0, 1], atol=TOL)


def test_below_limits_unreachable(rig):
    d = direction_from_angles(0.3, math.radians(3.0))  # inclination end stop is 4 deg
    assert len(arm_solutions(d, rig.lower[0], rig.upper[0], rig.lower[1], rig.upper[1])) == 0


def test_wraps_within_cable_limits(rig):
    sol = arm_solutions(direction_from_angles(0.0, 0.5), rig.lower[0], rig.upper[0], rig.lower[1], rig.upper[1])
    # camera rail +-270 deg: az 0 reachable at 0 and +-360? no: +-360 is outside; branch 1 at +-180
    assert sorted(np.round(np.degrees(sol[:, 0]), 6).tolist()) == [-180.0, 0.0, 180.0]


def test_config_solutions_keep_carriages_apart(rig, rng):
    for _ in range(200):
        v, l = random_directions(rng, 2, math.radians(5))
        q, br = config_solutions(rig, v, l)
        assert len(q) > 0
        assert carriage_gap_ok(q, rig.min_carriage_gap).all()
        gap = q[:, 2] - q[:, 0]
        assert np.all(gap >= rig.min_carriage_gap - 1e-12) and np.all(gap <= 2 * math.pi - rig.min_carriage_gap + 1e-12)
        vd = direction_from_arm_joints(q[:, 0], q[:, 1])
        ld = direction_from_arm_joints(q[:, 2], q[:, 3])
        assert np.allclose(vd, v, atol=TOL) and np.allclose(ld, l, atol=TOL)


def test_same_azimuth_needs_the_other_branch(rig):
    # camera and light in one vertical plane: the carriages cannot share the rail position,
    # so one arm must reach over the zenith
    q, br = config_solutions(rig, direction_from_angles(0.0, 0.5), direction_from_angles(0.0, 1.0))
    assert len(q) > 0
    assert np.all(br.sum(axis=1) == 1)


def test_check_directions_rejects_nan():
    with pytest.raises(RigTwinError, match="NaN"):
        check_directions([0.0, float("nan"), 1.0])
    with pytest.raises(RigTwinError, match="zero"):
        check_directions([0.0, 0.0, 0.0])
