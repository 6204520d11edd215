"""``ibsmc_offboard.frames``: the float-tuple rotation against the matrix one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ibsmc_offboard.frames import euler_to_quat, quat_rotate_inverse, quat_to_matrix

angle = st.floats(-math.pi, math.pi)
component = st.floats(-100.0, 100.0)


def test_a_vehicle_yawed_east_sees_north_on_its_left() -> None:
    q_ned_frd = euler_to_quat(0.0, 0.0, math.pi / 2)
    assert quat_rotate_inverse(q_ned_frd, (1.0, 0.0, 0.0)) == pytest.approx((0.0, -1.0, 0.0),
                                                                           abs=1e-12)
    # gravity's reaction (specific force at rest) is body -z whatever the heading
    assert quat_rotate_inverse(q_ned_frd, (0.0, 0.0, -9.81)) == pytest.approx(
        (0.0, 0.0, -9.81), abs=1e-12)


@given(angle, st.floats(-1.5, 1.5), angle, component, component, component)
def test_rotate_inverse_is_the_transposed_matrix(roll: float, pitch: float, yaw: float,
                                                  x: float, y: float, z: float) -> None:
    q_ned_frd = euler_to_quat(roll, pitch, yaw)
    v_frd = quat_rotate_inverse(q_ned_frd, (x, y, z))
    assert isinstance(v_frd, tuple) and all(isinstance(c, float) for c in v_frd)
    expected = quat_to_matrix(q_ned_frd).T @ np.array([x, y, z])
    np.testing.assert_allclose(v_frd, expected, rtol=0, atol=1e-9)
    # and back: v_ned = R_ned_frd @ v_frd
    np.testing.assert_allclose(quat_to_matrix(q_ned_frd) @ np.array(v_frd), [x, y, z],
                               rtol=0, atol=1e-9)
