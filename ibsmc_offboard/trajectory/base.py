"""What every reference shares: the :class:`Sample` a controller reads, the
:class:`Trajectory` protocol, the motion limits, the peaks and the PX4 defaults they
follow (SI units, PX4's local NED frame, docs/math.md §1)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
YawMode = Literal["fixed", "track", "waypoint"]
YAW_MODES: tuple[str, ...] = ("fixed", "track", "waypoint")
PHASES: tuple[str, ...] = ("takeoff", "track", "hold", "land")

# PX4 CONSTANTS_ONE_G (src/lib/geo/geo.h).
STANDARD_GRAVITY_M_S2 = 9.80665

# Defaults from PX4's multicopter auto-mode parameters (PX4 src/modules/mc_pos_control/*_params.c).
PX4_MPC_ACC_HOR_M_S2 = 3.0        # MPC_ACC_HOR: horizontal acceleration in auto modes
PX4_MPC_JERK_AUTO_M_S3 = 4.0      # MPC_JERK_AUTO: jerk limit in auto modes
PX4_MPC_TKO_SPEED_M_S = 1.5       # MPC_TKO_SPEED: takeoff climb speed
PX4_MPC_LAND_SPEED_M_S = 0.7      # MPC_LAND_SPEED: landing descent speed
# MPC_YAWRAUTO_MAX, the auto-mode yaw rate limit: 45 deg/s in PX4 v1.14's parameter
# metadata (later releases may differ).
PX4_MPC_YAWRAUTO_MAX_DEG_S = 45.0


@dataclass(frozen=True, slots=True)
class Sample:
    """The reference at one instant.

    ``p``, ``v``, ``a``: (3,) position (m), velocity (m/s), acceleration (m/s^2), local
    NED (the paper's z-up frame for :class:`PaperReference` only). ``yaw`` (rad, in
    (-pi, pi], clockwise from north seen from above), ``yaw_rate`` (rad/s). ``phase`` is
    one of "takeoff", "track", "hold", "land"; ``waypoint_index`` is the 0-based index
    of the waypoint flown toward (track), held at (hold), climbed toward (takeoff: 0) or
    last reached (land).
    """

    t: float
    p: FloatArray
    v: FloatArray
    a: FloatArray
    yaw: float
    phase: str
    waypoint_index: int
    yaw_rate: float = 0.0


class Trajectory(Protocol):
    """A reference the controller samples: defined for every t (s) since its start.

    Before 0 it gives the start; after ``duration_s`` it holds the final point with zero
    velocity and acceleration.
    """

    @property
    def duration_s(self) -> float: ...

    def sample(self, t: float) -> Sample: ...


@dataclass(frozen=True)
class MotionLimits:
    """The bounds a :class:`WaypointTrajectory` keeps exactly (SI units)."""

    max_accel_m_s2: float = PX4_MPC_ACC_HOR_M_S2
    max_jerk_m_s3: float = PX4_MPC_JERK_AUTO_M_S3
    max_yaw_rate_rad_s: float = math.radians(PX4_MPC_YAWRAUTO_MAX_DEG_S)

    def __post_init__(self) -> None:
        for name in ("max_accel_m_s2", "max_jerk_m_s3", "max_yaw_rate_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value}")


@dataclass(frozen=True)
class WaypointPass:
    """When the trajectory passes waypoint ``index`` and how close it is bound to pass.

    For a stop (or hold) ``t_s`` is the arrival and ``radius_m`` is 0; for a blended
    corner ``t_s`` is the middle of the blend and every point of the blend lies within
    ``radius_m`` (<= the requested blend radius) of the waypoint.
    """

    index: int
    t_s: float
    radius_m: float
    stop: bool


@dataclass(frozen=True)
class Peaks:
    """Largest speed (m/s), acceleration (m/s^2), jerk (m/s^3) and tilt (deg)."""

    speed_m_s: float
    accel_m_s2: float
    jerk_m_s3: float
    tilt_deg: float


def tilt_deg(a_ned: Sequence[float] | FloatArray, gravity_m_s2: float = STANDARD_GRAVITY_M_S2
             ) -> float:
    """Tilt (deg) needed for acceleration ``a_ned``: atan(|a_horizontal| / (g - a_down)).

    90 deg or more means the thrust would have to point sideways or down (g - a_down <= 0).
    """
    horizontal = math.hypot(float(a_ned[0]), float(a_ned[1]))
    vertical = gravity_m_s2 - float(a_ned[2])
    return math.degrees(math.atan2(horizontal, vertical))



def sampled_peaks(traj: Trajectory, dt_s: float = 0.01,
                  gravity_m_s2: float = STANDARD_GRAVITY_M_S2) -> Peaks:
    """Peaks of any :class:`Trajectory` by dense sampling every ``dt_s`` (jerk by finite
    differences of the sampled acceleration)."""
    n = max(2, int(math.ceil(traj.duration_s / dt_s)) + 1)
    ts = np.linspace(0.0, traj.duration_s, n)
    samples = [traj.sample(float(t)) for t in ts]
    v = np.array([s.v for s in samples])
    a = np.array([s.a for s in samples])
    h = float(ts[1] - ts[0]) if n > 1 else 1.0
    jerk = np.linalg.norm(np.diff(a, axis=0), axis=1) / h if h > 0 else np.zeros(1)
    return Peaks(float(np.max(np.linalg.norm(v, axis=1))),
                 float(np.max(np.linalg.norm(a, axis=1))),
                 float(np.max(jerk)) if jerk.size else 0.0,
                 max(tilt_deg(row, gravity_m_s2) for row in a))


