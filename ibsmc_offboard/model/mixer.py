"""Rotor geometry and mixing: rotor speeds squared <-> collective thrust and body torques.

Rotor i spins at ``Omega_i`` (rad/s) and gives a force ``kt Omega_i^2`` along the rotor
axis and a drag torque ``kd Omega_i^2`` about it (paper eq 4). A rotor at body position
``(x_i, y_i)`` whose spin vector is ``s_i`` times the body z axis puts on the body

* in the paper's z-up body frame (x forward, y left, z up; thrust ``+T`` along z):
  roll ``y_i F_i``, pitch ``-x_i F_i``, yaw ``-s_i kd Omega_i^2`` (the reaction torque);
* in FRD (x forward, y right, z down; thrust along ``-z``): roll ``-y_i F_i``, pitch
  ``x_i F_i``, yaw ``-s_i kd Omega_i^2`` with ``s_i`` now measured along the FRD z axis.

The two frames share the x axis and flip y and z, so the FRD rows are the z-up rows of
the same physical rotors times ``diag(1, 1, -1, -1)``.

Rotor numbering (docs/contracts.md):

* ``"plus"``: the paper's eq 7, rotor 1 on +x, 2 on -y, 3 on -x, 4 on +y of the z-up
  body frame (array index 0..3 holds rotors 1..4); rotors 1/3 spin about +z (counter-
  clockwise seen from above), 2/4 about -z. This reproduces eq 7 term for term:
  ``M_phi = d kt (O4^2 - O2^2)``, ``M_theta = d kt (O3^2 - O1^2)``,
  ``M_psi = kd (O2^2 + O4^2 - O1^2 - O3^2)``.
* ``"x"``: PX4's quad-X order (airframe 4001_quad_x): 0 front right CCW, 1 rear left CCW,
  2 front left
  CW, 3 rear right CW, each at ``arm_length`` from the centre on a diagonal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..paramtypes import Airframe

FloatArray = NDArray[np.float64]

FRAMES = ("zup", "ned")

# Rotor layouts in the z-up body frame (x forward, y left): (x/d, y/d, spin along +z_up).
_S = math.sqrt(0.5)
_LAYOUT_ZUP: dict[str, tuple[tuple[float, float, float], ...]] = {
    # eq 7: rotor 1 on +x, 2 on -y, 3 on -x, 4 on +y; 1/3 CCW (spin up), 2/4 CW.
    "plus": ((1.0, 0.0, 1.0), (0.0, -1.0, -1.0), (-1.0, 0.0, 1.0), (0.0, 1.0, -1.0)),
    # PX4 quad-X (airframe 4001_quad_x): front right CCW, rear left CCW, front left CW, rear
    # right CW.
    "x": ((_S, -_S, 1.0), (-_S, _S, 1.0), (_S, _S, -1.0), (-_S, -_S, -1.0)),
}


def check_frame(frame: str) -> None:
    if frame not in FRAMES:
        raise ValueError(f"frame must be 'zup' or 'ned', got {frame!r}")


def rotor_layout(airframe: Airframe, frame: str) -> tuple[tuple[float, float, float], ...]:
    """Per rotor ``(x_m, y_m, spin)`` in the body frame of ``frame``.

    ``spin`` is +1 when the rotor's angular velocity points along that frame's body +z.
    """
    check_frame(frame)
    d = airframe.arm_length_m
    out = []
    for x, y, s in _LAYOUT_ZUP[airframe.geometry]:
        if frame == "zup":
            out.append((x * d, y * d, s))
        else:  # FRD: y and z flip
            out.append((x * d, -y * d, -s))
    return tuple(out)


def mixer_matrix(airframe: Airframe, frame: str) -> FloatArray:
    """(4, 4) matrix M with ``[T, Mx, My, Mz] = M @ Omega^2`` (eq 8 for "plus", z-up).

    T is the collective thrust (N, along body +z in "zup", along body -z in "ned"); the
    torques are body-frame components (N m) of the frame's body axes.
    """
    return np.array(_mixer_rows(airframe, frame))


def _mixer_rows(airframe: Airframe, frame: str) -> tuple[tuple[float, ...], ...]:
    kt = airframe.thrust_coeff_n_s2
    kd = airframe.drag_coeff_n_m_s2
    layout = rotor_layout(airframe, frame)
    thrust = tuple(kt for _ in layout)
    if frame == "zup":
        roll = tuple(y * kt for _, y, _ in layout)
        pitch = tuple(-x * kt for x, _, _ in layout)
    else:
        roll = tuple(-y * kt for _, y, _ in layout)
        pitch = tuple(x * kt for x, _, _ in layout)
    yaw = tuple(-s * kd for _, _, s in layout)
    return (thrust, roll, pitch, yaw)


def mix(airframe: Airframe, omega_sq: Sequence[float] | FloatArray, frame: str
        ) -> tuple[float, FloatArray]:
    """Collective thrust (N) and body torque (3,) (N m) of rotor speeds squared."""
    u = mixer_matrix(airframe, frame) @ np.asarray(omega_sq, dtype=float)
    return float(u[0]), u[1:4].copy()


def unmix(airframe: Airframe, thrust_n: float, torque_body: Sequence[float] | FloatArray,
          frame: str) -> FloatArray:
    """Rotor speeds squared (4,) that produce ``thrust_n`` and ``torque_body`` (eq 30).

    The result is the exact inverse of :func:`mix` and may be negative (a thrust or
    torque the rotors cannot produce); :func:`omega_from_omega_sq` and
    :func:`saturate_rotor_speeds` turn it into achievable speeds.
    """
    inv = _unmix_matrix(airframe, frame)
    u = (float(thrust_n), *(float(m) for m in torque_body))
    return np.array([sum(r[j] * u[j] for j in range(4)) for r in inv])


_UNMIX_CACHE: dict[tuple[int, str], tuple[Airframe, tuple[tuple[float, ...], ...]]] = {}


def _unmix_matrix(airframe: Airframe, frame: str) -> tuple[tuple[float, ...], ...]:
    key = (id(airframe), frame)
    hit = _UNMIX_CACHE.get(key)
    if hit is not None and hit[0] is airframe:
        return hit[1]
    inv = np.linalg.inv(mixer_matrix(airframe, frame))
    rows = tuple(tuple(float(v) for v in row) for row in inv)
    if len(_UNMIX_CACHE) > 64:
        _UNMIX_CACHE.clear()
    _UNMIX_CACHE[key] = (airframe, rows)
    return rows


def unmix_floats(airframe: Airframe, thrust_n: float, mx: float, my: float, mz: float,
                 frame: str) -> tuple[float, float, float, float]:
    """:func:`unmix` on plain floats (the hot path of the simulation loops)."""
    r0, r1, r2, r3 = _unmix_matrix(airframe, frame)
    return (r0[0] * thrust_n + r0[1] * mx + r0[2] * my + r0[3] * mz,
            r1[0] * thrust_n + r1[1] * mx + r1[2] * my + r1[3] * mz,
            r2[0] * thrust_n + r2[1] * mx + r2[2] * my + r2[3] * mz,
            r3[0] * thrust_n + r3[1] * mx + r3[2] * my + r3[3] * mz)


def omega_from_omega_sq(airframe: Airframe, omega_sq: Sequence[float] | FloatArray
                        ) -> FloatArray:
    """Rotor speeds (rad/s) for speeds squared, negative squares taken as 0, saturated."""
    lo = airframe.rotor_speed_min_rad_s
    hi = airframe.rotor_speed_max_rad_s
    return np.array([min(hi, max(lo, math.sqrt(max(0.0, float(s))))) for s in omega_sq])


def saturate_rotor_speeds(airframe: Airframe, omega: Sequence[float] | FloatArray
                          ) -> FloatArray:
    """Clamp rotor speeds (rad/s) to ``[rotor_speed_min, rotor_speed_max]`` per rotor."""
    lo = airframe.rotor_speed_min_rad_s
    hi = airframe.rotor_speed_max_rad_s
    return np.array([min(hi, max(lo, float(w))) for w in omega])
