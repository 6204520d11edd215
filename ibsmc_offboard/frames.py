"""Rotations: ZYX Euler angles, quaternions (w, x, y, z) and matrices, and yaw wrap.

Conventions (docs/math.md §1): ``R_ned_frd`` maps body-frame vectors into the world frame,
``v_ned = R_ned_frd @ v_frd``; ``q_ned_frd`` is the same rotation as a Hamilton unit
quaternion, scalar first, as on the MAVLink wire. Euler angles are ZYX (yaw, then pitch,
then roll) with ``R = Rz(yaw) Ry(pitch) Rx(roll)``. The same formulas serve the paper's
z-up frame, where the body frame is z-up too. This module is the only place conversions live.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

Q_IDENTITY: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


def wrap_pi(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def euler_to_matrix(roll: float, pitch: float, yaw: float) -> FloatArray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (body to world); eq 1 of the paper, transposed."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def matrix_to_euler(R: FloatArray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a rotation matrix, pitch in [-pi/2, pi/2]."""
    sp = -float(R[2, 0])
    sp = max(-1.0, min(1.0, sp))
    pitch = math.asin(sp)
    roll = math.atan2(float(R[2, 1]), float(R[2, 2]))
    yaw = math.atan2(float(R[1, 0]), float(R[0, 0]))
    return roll, pitch, yaw


def euler_to_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) of the ZYX Euler angles."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    w = cr * cp * cy + sr * sp * sy
    x = sr * cp * cy - cr * sp * sy
    y = cr * sp * cy + sr * cp * sy
    z = cr * cp * sy - sr * sp * cy
    return (w, x, y, z)


def quat_to_euler(q: Sequence[float]) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a quaternion (w, x, y, z); q need not be normalised."""
    w, x, y, z = quat_normalize(q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def quat_normalize(q: Sequence[float]) -> tuple[float, float, float, float]:
    n = math.sqrt(sum(c * c for c in q))
    if not n > 0 or not math.isfinite(n):
        raise ValueError("quaternion has zero or non-finite norm")
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_to_matrix(q: Sequence[float]) -> FloatArray:
    """Rotation matrix of a (w, x, y, z) quaternion."""
    w, x, y, z = quat_normalize(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def quat_rotate_inverse(q_ned_frd: Sequence[float], v_ned: Sequence[float]
                        ) -> tuple[float, float, float]:
    """``v_frd = R_ned_frd^T v_ned``: a world (NED) vector in the body frame of ``q_ned_frd``.

    Floats in, a tuple out, and ``q`` is taken to be a unit quaternion (not normalised
    here): the mock's sensors call this at the physics rate, where
    ``quat_to_matrix(q).T @ v`` costs about five times as much.
    """
    qw, qx, qy, qz = q_ned_frd
    vx, vy, vz = v_ned
    return ((1 - 2 * (qy * qy + qz * qz)) * vx + 2 * (qx * qy + qw * qz) * vy
            + 2 * (qx * qz - qw * qy) * vz,
            2 * (qx * qy - qw * qz) * vx + (1 - 2 * (qx * qx + qz * qz)) * vy
            + 2 * (qy * qz + qw * qx) * vz,
            2 * (qx * qz + qw * qy) * vx + 2 * (qy * qz - qw * qx) * vy
            + (1 - 2 * (qx * qx + qy * qy)) * vz)


def matrix_to_quat(R: FloatArray) -> tuple[float, float, float, float]:
    """Quaternion (w, x, y, z) with w >= 0 of a rotation matrix (Shepperd's method)."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = quat_normalize((float(w), float(x), float(y), float(z)))
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def quat_multiply(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product a * b."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_conjugate(q: Sequence[float]) -> tuple[float, float, float, float]:
    return (q[0], -q[1], -q[2], -q[3])


def rotation_angle_between(q1: Sequence[float], q2: Sequence[float]) -> float:
    """Angle (rad, in [0, pi]) of the rotation taking attitude q1 to q2 (q and -q equal)."""
    a = quat_normalize(q1)
    b = quat_normalize(q2)
    dot = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    return 2.0 * math.acos(min(1.0, dot))


def euler_rates_from_body_rates(roll: float, pitch: float, omega_body: Sequence[float]
                                ) -> tuple[float, float, float]:
    """eta_dot = W^-1 omega (paper eq 3), ZYX Euler angles."""
    p, q, r = omega_body
    sr, cr = math.sin(roll), math.cos(roll)
    cp = math.cos(pitch)
    tp = math.tan(pitch)
    return (p + sr * tp * q + cr * tp * r,
            cr * q - sr * r,
            (sr * q + cr * r) / cp)


def body_rates_from_euler_rates(roll: float, pitch: float, eta_dot: Sequence[float]
                                ) -> tuple[float, float, float]:
    """omega = W eta_dot (paper eq 2)."""
    dr, dp, dy = eta_dot
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    return (dr - sp * dy, cr * dp + sr * cp * dy, -sr * dp + cr * cp * dy)
