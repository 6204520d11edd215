"""Reference trajectories for real flight: smooth, jerk-limited waypoint trajectories.

Everything here is in PX4's local NED frame (docs/math.md §1), SI units. The paper's own z-up
reference (docs/math.md §6) for the offline replication is :mod:`.paper`.

The package in rooms: :mod:`.base` (the :class:`Sample` every reference gives, the
:class:`Trajectory` protocol, :class:`MotionLimits`, peaks, the PX4 defaults),
:mod:`.profile` (the jerk-limited velocity change and the piece builder), :mod:`.yaw`
(the yaw timeline), :mod:`.plan` (:func:`plan_waypoints`, the planner, in small steps),
:mod:`.waypoint` (the frozen :class:`WaypointTrajectory` it returns: samples and peaks),
:mod:`.hold` (the references not planned ahead: :class:`HoldReference`, hover at a point,
and :class:`DescentPlan`, the controlled landing), :mod:`.paper` (:class:`PaperReference`).
Every reference gives :class:`Sample` values (the hold and descent ones, its shape).

The smooth trajectory (:class:`WaypointTrajectory`)
---------------------------------------------------
The flight is a sequence of *velocity transitions* and constant-velocity pieces. A
transition takes the velocity vector from ``v_a`` to ``v_b`` along the straight line
between them in velocity space, ``v(t) = v_a + g(t) (v_b - v_a)``, where ``g`` is the
minimum-time jerk-limited (trapezoidal-acceleration) profile from 0 to 1 for the speed
change ``|v_b - v_a|``: jerk ``+j``, then constant acceleration, then jerk ``-j``. So:

* every piece has a constant jerk vector: position is a cubic, velocity a quadratic,
  acceleration linear in time, and p, v and a are continuous everywhere (each transition
  starts and ends with zero acceleration);
* ``|a| <= max_accel`` and ``|jerk| <= max_jerk`` hold exactly (they are the profile's own
  bounds along one direction), and ``|v| <= max(|v_a|, |v_b|)`` because the norm is
  convex; every ``v_a``, ``v_b`` is a leg's velocity, so the speed never exceeds the leg
  speeds;
* a *corner* between legs ``u_in`` (speed ``V_in``) and ``u_out`` (``V_out``) is one
  transition from ``lam V_in u_in`` to ``lam V_out u_out``, started a distance
  ``D_in = lam V_in T / 2`` before the waypoint (``T`` the transition time). The
  transition's displacement is ``T (v_a + v_b) / 2``, so it ends exactly ``D_out =
  lam V_out T / 2`` along the next leg, and every point of it lies in the triangle
  (waypoint, entry point, exit point) -- hence within ``max(D_in, D_out)`` of the
  waypoint and inside the convex hull of the waypoints. ``lam`` in [0, 1] is the largest
  corner speed factor that keeps ``max(D_in, D_out)`` within the blend radius and each
  blend within half of its legs; ``lam = 0`` is a full stop;
* along each leg, between the blends, a jerk-limited speed profile goes from the entry
  speed up to the highest cruise speed (at most the leg's speed) that fits and down to
  the exit speed. A backward then a forward pass over the corners lowers corner speeds
  where a leg is too short to change speed (the look-ahead of CNC planners).

Takeoff is a rest-to-rest vertical climb from the start point to the takeoff height at
the climb speed, then (optionally) a hover; landing is a rest-to-rest vertical descent at
the descent speed to the ground. ``Sample.phase`` is "takeoff", "track", "hold" or "land".

Yaw is planned on its own timeline as rate-limited moves toward targets (fixed, along the
track, or per waypoint), each a quintic "smootherstep" (yaw rate and yaw acceleration
continuous, peak rate ``15/8 |dpsi| / T`` set to the limit), taking the short way round
and wrapped to (-pi, pi] on output.

Sampling is a bisection over the piece start times and a cubic evaluation, cheap enough
for a 250 Hz control loop. Peaks are exact: within one piece |v| is largest at an end
(v moves monotonically along a line), |a| too (a is linear) and so is the tilt (its
sub-level sets are convex cones).
"""

from __future__ import annotations

from .base import (
    PHASES,
    PX4_MPC_ACC_HOR_M_S2,
    PX4_MPC_JERK_AUTO_M_S3,
    PX4_MPC_LAND_SPEED_M_S,
    PX4_MPC_TKO_SPEED_M_S,
    PX4_MPC_YAWRAUTO_MAX_DEG_S,
    STANDARD_GRAVITY_M_S2,
    YAW_MODES,
    FloatArray,
    MotionLimits,
    Peaks,
    Sample,
    Trajectory,
    WaypointPass,
    YawMode,
    sampled_peaks,
    tilt_deg,
)
from .hold import DescentPlan, HoldReference
from .paper import PAPER_WAYPOINTS, PaperReference
from .plan import HEADING_MIN_RUN_M, plan_waypoints
from .profile import transition_distance_m, transition_time_s
from .waypoint import WaypointTrajectory

__all__ = [
    "HEADING_MIN_RUN_M", "PAPER_WAYPOINTS", "PHASES", "PX4_MPC_ACC_HOR_M_S2",
    "PX4_MPC_JERK_AUTO_M_S3", "PX4_MPC_LAND_SPEED_M_S", "PX4_MPC_TKO_SPEED_M_S",
    "PX4_MPC_YAWRAUTO_MAX_DEG_S", "STANDARD_GRAVITY_M_S2", "YAW_MODES", "DescentPlan",
    "FloatArray", "HoldReference", "MotionLimits", "PaperReference", "Peaks", "Sample",
    "Trajectory", "WaypointPass", "WaypointTrajectory", "YawMode", "plan_waypoints",
    "sampled_peaks", "tilt_deg", "transition_distance_m", "transition_time_s",
]
