"""Can the rotors fly this path? The wrench a reference needs against what the rotors give.

For every sample of a reference (a planned mission's trajectory), the force the rotors
must make is, in NED (docs/math.md §2, eq 10 with the wind as an external force):

    m a = F_rotors + m g e3 + F_ext      so      F_rotors = -(m (g e3 - a) + F_ext)
    F_ext = k_wind (w + gust) - k_drag v  (+ the paper's d1 while it acts, docs/math.md §6)

as the mock applies them (``sitl_mock.world``: the wind as the force ``k (v_wind + gust)``
with ``k`` the airframe's k1..k3, or 0.25 N s/m when those are zero, the plant's own
``-k v`` drag as configured). The collective thrust is ``T = |F_rotors|`` and the tilt is
the angle of ``F_rotors`` from straight up. The body torque the rotors must make is
``-d2`` while the paper's d2 acts (``J w' = M_rotors + d2 = 0``; its mean: the rate
loop's integral carries the mean, its noise averages over the motors' lag), zero
otherwise: the plant has no rotational drag (k4..k6 = 0) and no rotor inertia (Ir = 0)
by default, so steady flight needs no torque at all. (Until 2026-12-25 the rotors were
asked for ``+d2``, the disturbance itself: the load fell on the wrong rotors, and the
campaign's draws 34, 59, 76 of seed 2021, a weak motor 0 being the one that must work
hardest against d2, were called flyable.) d2's yaw part is let go in the utilisation
(PX4's allocation desaturates yaw first), but it is not harmless: with no yaw drag a yaw
torque the rotors cannot make spins the vehicle up for d2's 5 s (those draws: 4-5 rad/s,
then both controllers lost height and position). :attr:`Feasibility.yaw_utilisation`
says what the worst sample asks of the rotors with d2's yaw made too.

A quadrotor has four rotors and four things to make (T and three torques), so the rotor
thrusts are unique: ``f = E^-1 [T, Mx, My, Mz]`` with ``E`` the airframe's mixer
(:func:`~ibsmc_offboard.model.mixer_matrix`, per unit rotor thrust). Rotor ``i`` gives at
most ``eff_i kt Omega_max^2`` (a weak motor's efficiency scales its thrust, as the mock's
motor fault does). The yaw torque is part of the wrench on purpose: with no yaw drag, a
yaw torque the rotors do not balance spins the vehicle up without bound, so a wrench that
keeps roll and pitch only by giving up yaw is not flyable. That makes one weak motor the
bound on every rotor: with zero torque all four make ``T/4`` (``T <= 4 eff_min F_max``).

PX4's allocation with airmode off (``ControlAllocationSequentialDesaturation``; the
mock's :class:`sitl_mock.control.Allocator`) answers a wrench it cannot make by lowering
the collective thrust to keep roll and pitch: an over-demand shows as lost altitude.
Above what the rotors give the path is *infeasible* for any controller; within it the
feedback needs headroom to correct errors, which the caller asks for as a margin.

The *utilisation* of a sample is ``max_i f_i / f_max_i`` (a rotor asked for a negative
thrust counts as above 1 by the shortfall); a path's is its worst sample's. Slowing a path
down by a time scale ``s`` (t -> t / s) scales its velocity by ``s`` and its acceleration
by ``s^2``: :func:`max_time_scale` finds the largest ``s`` that keeps a utilisation.

Pure: no clock, no file, no logging.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .model import mixer_matrix
from .model.disturbance import D1_STATIC_N, D1_WINDOW_S, D2_STATIC_N_M, D2_WINDOW_S
from .paramtypes import Airframe
from .trajectory.base import Trajectory

__all__ = [
    "DEFAULT_WIND_DRAG_N_S_M",
    "GUST_SIGMAS",
    "PREFLIGHT_MARGIN",
    "Conditions",
    "Feasibility",
    "assess",
    "max_time_scale",
    "preflight_refusal",
    "rotor_thrusts",
    "segment_name",
]

#: the mock's wind force coefficient when the airframe has no translational drag
#: (``sitl_mock.world.WindConfig.wind_drag_n_s_m``): 0.25 N s/m
DEFAULT_WIND_DRAG_N_S_M = 0.25
#: gusts are bounded at this many standard deviations (a first-order Gauss-Markov
#: process per axis: about 95 % of the time within 2 sigma)
GUST_SIGMAS = 2.0
#: the share of the rotors' capacity a mission may plan to use before takeoff
#: (``ibsmc-fly`` refuses above 1 - this): the feedback's headroom over the feed-forward.
#: The project's choice (neither PX4 nor the paper gives one): 0.2 leaves the IB-SMC's
#: integral room to absorb a 20 % hover-thrust error (the campaign's MPC_THR_HOVER range)
PREFLIGHT_MARGIN = 0.2
#: the reference is sampled this often (s) for the check: a jerk-limited peak of
#: acceleration is missed by at most jerk * dt / 2 (0.02 m/s^2 at 2 m/s^3)
SAMPLE_DT_S = 0.02


@dataclass(frozen=True)
class Conditions:
    """What the world holds against the vehicle (SI, NED).

    ``mass_kg`` None: the airframe's. ``motor_eff``: each rotor's share of its full thrust
    (PX4's motor order). ``paper_disturbances``: the paper's d1/d2 (docs/math.md §6),
    their clock ``t_exp = t_ref / time_scale + disturbance_offset_s``.
    ``thrust_max_norm``: PX4's MPC_THR_MAX (the collective is at most this share).
    ``tilt_max_rad``: the flight's tilt limit (None: none)."""

    mass_kg: float | None = None
    motor_eff: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_m_s: float = 0.0
    wind_drag_n_s_m: float = DEFAULT_WIND_DRAG_N_S_M
    paper_disturbances: bool = False
    disturbance_offset_s: float = 0.0
    thrust_max_norm: float = 1.0
    tilt_max_rad: float | None = None

    def __post_init__(self) -> None:
        if len(self.motor_eff) != 4 or not all(0.0 <= e <= 1.0 for e in self.motor_eff):
            raise ValueError("motor_eff: four efficiencies within 0..1")
        if self.mass_kg is not None and not (math.isfinite(self.mass_kg)
                                             and self.mass_kg > 0):
            raise ValueError("mass_kg must be finite and > 0")
        if not 0.0 < self.thrust_max_norm <= 1.0:
            raise ValueError("thrust_max_norm must be within (0, 1]")


@dataclass(frozen=True)
class Feasibility:
    """A path's verdict. ``utilisation``: its worst sample's (see the module docstring);
    ``tilt_deg``: the largest tilt it needs; ``binding``: "thrust" (a rotor at its
    limit) or "tilt" (the tilt limit) at the worst sample; ``worst_t_s``, ``phase``,
    ``waypoint_index``: where. ``lag_m``: how far behind the reference the vehicle falls
    while the path asks more than the rotors give, at best (the shortfall of acceleration,
    ``(1 - 1/utilisation) T / m``, integrated twice over each run above the rotors; a
    short peak leaves centimetres, a sustained one metres)."""

    utilisation: float
    tilt_deg: float
    binding: str
    worst_t_s: float
    phase: str
    waypoint_index: int
    hover_utilisation: float         # hovering still in calm air (payload and motors)
    lag_m: float = 0.0               # the largest lag the rotors' shortfall leaves (m)
    samples: int = field(default=0, compare=False)
    #: the worst utilisation with the paper's d2 yaw torque made too (0: no yaw torque
    #: acts): above 1 the rotors cannot hold the heading while d2 acts, and with no yaw
    #: drag the vehicle spins up
    yaw_utilisation: float = 0.0

    def yaw_held(self, margin: float = 0.0) -> bool:
        """The rotors can cancel d2's yaw torque too, with ``margin`` (0..1) to spare."""
        return self.yaw_utilisation <= 1.0 - margin

    def ok(self, margin: float = 0.0) -> bool:
        """Within the rotors' capacity less ``margin`` (0..1) and within the tilt limit."""
        return self.utilisation <= 1.0 - margin and self.binding != "tilt"


def _unmix_per_thrust(airframe: Airframe) -> np.ndarray:
    """(4, 4): rotor thrusts (N) of [T, Mx, My, Mz] (NED/FRD), the mixer's inverse."""
    E = mixer_matrix(airframe, "ned") / airframe.thrust_coeff_n_s2
    return np.linalg.inv(E)


def rotor_thrusts(airframe: Airframe, thrust_n: float, torque_frd_n_m: Sequence[float]
                  ) -> np.ndarray:
    """The four rotor thrusts (N, PX4's order) that make ``thrust_n`` and the body torque."""
    u = np.array([thrust_n, *torque_frd_n_m], dtype=float)
    out: np.ndarray = _unmix_per_thrust(airframe) @ u
    return out


def _utilisation(f: np.ndarray, f_max: np.ndarray, f_min: float, f_full: float) -> float:
    util = float(np.max(f / np.maximum(f_max, 1e-12)))
    low = float(np.min(f - f_min))
    if low < 0.0:
        util = max(util, 1.0 - low / f_full)
    return util


def _util_yaw_free(f: np.ndarray, yaw_col: np.ndarray, f_max: np.ndarray, f_min: float,
                   f_full: float, yaw_n_m: float) -> float:
    """The least utilisation over the yaw torque actually made, between none and the one
    asked (``f`` makes ``yaw_n_m``; ``yaw_col`` the rotor thrusts per N m of yaw): the
    utilisation is convex in it, so a golden-section search finds the least."""
    def u(frac: float) -> float:
        return _utilisation(f - frac * yaw_n_m * yaw_col, f_max, f_min, f_full)

    lo, hi = 0.0, 1.0
    r = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = hi - r * (hi - lo), lo + r * (hi - lo)
    ua, ub = u(a), u(b)
    for _ in range(30):
        if ua <= ub:
            hi, b, ub = b, a, ua
            a = hi - r * (hi - lo)
            ua = u(a)
        else:
            lo, a, ua = a, b, ub
            b = lo + r * (hi - lo)
            ub = u(b)
    return min(ua, ub, u(0.0), u(1.0))


def segment_name(phase: str, waypoint_index: int, names: Sequence[str]) -> str:
    """A mission segment in words: "takeoff to P1", "P1 -> P2", "hold at P2", "land"."""
    def name(i: int) -> str:
        return names[i] if 0 <= i < len(names) else f"waypoint {i}"

    if phase == "takeoff":
        return f"takeoff to {name(0)}" if names else "takeoff"
    if phase == "track":
        return f"{name(waypoint_index - 1)} -> {name(waypoint_index)}" \
            if waypoint_index >= 1 else f"to {name(waypoint_index)}"
    if phase == "hold":
        return f"hold at {name(waypoint_index)}"
    return phase


def assess(trajectory: Trajectory, airframe: Airframe, cond: Conditions | None = None, *,
           time_scale: float = 1.0, dt_s: float = SAMPLE_DT_S) -> Feasibility:
    """The wrench ``trajectory`` needs at ``time_scale`` (1: as planned) against the
    rotors of ``airframe`` under ``cond`` (see the module docstring)."""
    cond = cond or Conditions()
    if not time_scale > 0:
        raise ValueError("time_scale must be > 0")
    m = airframe.mass_kg if cond.mass_kg is None else cond.mass_kg
    g = airframe.gravity_m_s2
    f_full = airframe.thrust_coeff_n_s2 * airframe.rotor_speed_max_rad_s ** 2
    f_min = airframe.thrust_coeff_n_s2 * airframe.rotor_speed_min_rad_s ** 2
    # MPC_THR_MAX caps the collective: every rotor's share of it
    f_max = np.array([e * f_full for e in cond.motor_eff]) * cond.thrust_max_norm
    unmix = _unmix_per_thrust(airframe)
    kd = np.asarray(airframe.translational_drag_n_s_m, dtype=float)
    kw = kd if np.any(kd) else np.full(3, cond.wind_drag_n_s_m)
    w = np.asarray(cond.wind_ned_m_s, dtype=float)
    gust = GUST_SIGMAS * cond.gust_sigma_m_s * kw
    d1 = np.array([D1_STATIC_N, -D1_STATIC_N, -D1_STATIC_N])        # NED (frame flip)
    d2 = np.array([D2_STATIC_N_M, -D2_STATIC_N_M, -D2_STATIC_N_M])  # FRD

    hover = unmix @ np.array([m * g, 0.0, 0.0, 0.0])
    hover_util = _utilisation(hover, f_max, f_min, f_full)
    dur = float(trajectory.duration_s)
    n = max(2, int(math.ceil(dur / dt_s)) + 1)
    util_worst = -math.inf
    at_util: tuple[float, str, int] = (0.0, "", 0)
    at_tilt: tuple[float, str, int] | None = None
    tilt_worst = 0.0
    # the lag an over-demand leaves: the shortfall of acceleration integrated twice over
    # each run of samples above the rotors (the run's end: spare thrust to catch up)
    v_lag = p_lag = lag_max = 0.0
    yaw_util_worst = 0.0
    step = dur / (n - 1)
    cos_lim = math.cos(cond.tilt_max_rad) if cond.tilt_max_rad is not None else -1.0
    for k in range(n):
        tau = min(dur, k * dt_s)
        s = trajectory.sample(tau)
        v = np.asarray(s.v, dtype=float) * time_scale
        a = np.asarray(s.a, dtype=float) * time_scale ** 2
        t_exp = tau / time_scale + cond.disturbance_offset_s
        f_ext = kw * w - kd * v
        torque = np.zeros(3)
        if cond.paper_disturbances:
            if D1_WINDOW_S[0] <= t_exp < D1_WINDOW_S[1]:
                f_ext = f_ext + d1
            if D2_WINDOW_S[0] <= t_exp < D2_WINDOW_S[1]:
                torque = -d2        # the rotors cancel the disturbance
        need = m * (np.array([0.0, 0.0, g]) - a) + f_ext     # -F_rotors
        # gusts: their bound added where it hurts (the horizontal push, and downward)
        if gust[0] > 0.0 or gust[2] > 0.0:
            h = math.hypot(float(need[0]), float(need[1]))
            ux, uy = (need[0] / h, need[1] / h) if h > 1e-9 else (1.0, 0.0)
            need = need + np.array([gust[0] * ux, gust[1] * uy, gust[2]])
        thrust = float(np.linalg.norm(need))
        cos_tilt = float(need[2]) / thrust if thrust > 0 else 1.0
        tilt_worst = max(tilt_worst, math.degrees(math.acos(max(-1.0, min(1.0, cos_tilt)))))
        f = unmix @ np.array([thrust, *torque])
        if torque[2] != 0.0:
            # a passing yaw torque (d2) PX4's allocation lets go first (yaw desaturated
            # last: ControlAllocationSequentialDesaturation): the vehicle yaws for a
            # while, it does not fall; the rotors then make whatever yaw is best
            util = _util_yaw_free(f, unmix[:, 3], f_max, f_min, f_full, torque[2])
            yaw_util_worst = max(yaw_util_worst, _utilisation(f, f_max, f_min, f_full))
        else:
            util = _utilisation(f, f_max, f_min, f_full)
        if util > 1.0:
            v_lag += (1.0 - 1.0 / util) * thrust / m * step / time_scale
            p_lag += v_lag * step / time_scale
            lag_max = max(lag_max, p_lag)
        else:
            v_lag = p_lag = 0.0
        where = (tau, str(s.phase), int(s.waypoint_index))
        if cos_tilt < cos_lim and at_tilt is None:
            at_tilt = where
        if util > util_worst:
            util_worst, at_util = util, where
    binding = "thrust" if at_tilt is None or util_worst > 1.0 else "tilt"
    at = at_util if binding == "thrust" else at_tilt
    assert at is not None
    return Feasibility(utilisation=util_worst, tilt_deg=tilt_worst, binding=binding,
                       worst_t_s=at[0], phase=at[1], waypoint_index=at[2],
                       hover_utilisation=hover_util, lag_m=lag_max, samples=n,
                       yaw_utilisation=yaw_util_worst)


def max_time_scale(trajectory: Trajectory, airframe: Airframe, cond: Conditions | None = None,
                   *, margin: float = 0.0, upper: float = 1.0, iterations: int = 16,
                   dt_s: float = SAMPLE_DT_S) -> float:
    """The largest time scale in (0, ``upper``] at which the path is feasible with
    ``margin`` (bisection; the need grows with the scale); 0 when even hovering in the
    wind is not (the vehicle cannot fly this at any speed)."""
    cond = cond or Conditions()
    if assess(trajectory, airframe, cond, time_scale=upper, dt_s=dt_s).ok(margin):
        return upper
    lo, hi = 0.0, upper
    tiny = 1e-3 * upper
    if not assess(trajectory, airframe, cond, time_scale=tiny, dt_s=dt_s).ok(margin):
        return 0.0
    lo = tiny
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        if assess(trajectory, airframe, cond, time_scale=mid, dt_s=dt_s).ok(margin):
            lo = mid
        else:
            hi = mid
    return lo


def _segment_key(mission: Any, phase: str, waypoint_index: int) -> tuple[Any, ...]:
    """The mission file's key that sets the speed of a segment (for the error's line)."""
    doc = getattr(mission, "document", None)
    data = doc.data if doc is not None and isinstance(doc.data, dict) else {}
    if phase == "takeoff":
        return ("takeoff", "climb_speed_m_s")
    if phase == "land":
        return ("land", "descent_speed_m_s")
    items = data.get("waypoints")
    i = max(0, waypoint_index)
    if isinstance(items, list) and i < len(items) and isinstance(items[i], dict) \
            and "speed_m_s" in items[i]:
        return ("waypoints", i, "speed_m_s")
    return ("speed_m_s",) if "speed_m_s" in data else ("waypoints", i)


def preflight_refusal(plan: Any, airframe: Airframe, *, hover_thrust_norm: float | None = None,
                      tilt_max_rad: float | None = None, thrust_max_norm: float = 1.0,
                      margin: float = PREFLIGHT_MARGIN) -> Exception | None:
    """Why ``plan`` (a :class:`~ibsmc_offboard.mission.Plan`) must not be flown by this
    airframe, as the mission's own :class:`~ibsmc_offboard.errors.MissionError` naming
    the segment (and the file's key that sets its speed) and the speed it can fly; None
    when it may.

    ``hover_thrust_norm``: the vehicle's measured hover thrust (MPC_THR_HOVER), when known:
    the weight it says, ``hover * kt Omega_max^2 * 4``, stands for the airframe's mass (a
    payload, weaker rotors and a sagging battery all show in it). The plan may use at most
    ``1 - margin`` of the rotors (:data:`PREFLIGHT_MARGIN`) and ``tilt_max_rad``."""
    mass = None
    if hover_thrust_norm is not None and math.isfinite(hover_thrust_norm) \
            and hover_thrust_norm > 0:
        mass = hover_thrust_norm * airframe.max_thrust_n / airframe.gravity_m_s2
    cond = Conditions(mass_kg=mass, thrust_max_norm=thrust_max_norm, tilt_max_rad=tilt_max_rad)
    traj = plan.trajectory
    f = assess(traj, airframe, cond)
    if f.ok(margin):
        return None
    mission = plan.mission
    names = [w[0] for w in plan.waypoints_ned]
    seg = segment_name(f.phase, f.waypoint_index, names)
    what = (f"{f.utilisation:.0%} of the rotors' thrust" if f.binding == "thrust" else
            f"{f.tilt_deg:.1f} deg of tilt, above the limit "
            f"{math.degrees(tilt_max_rad or 0.0):.1f} deg")
    src = ("MPC_THR_HOVER " f"{hover_thrust_norm:.3f}" if mass is not None
           else f"the airframe's hover thrust {airframe.hover_thrust_norm:.3f}")
    head = (f"segment {seg} (t={f.worst_t_s:.1f} s) needs {what}; {airframe.name} may plan "
            f"for {1.0 - margin:.0%} ({src})")
    s = max_time_scale(traj, airframe, cond, margin=margin)
    if s <= 0.0:
        msg = (f"{head}: it cannot fly this mission at any speed (hovering needs "
               f"{f.hover_utilisation:.0%})")
    else:
        lim = mission.limits
        speed = max(w.speed_m_s for w in mission.waypoints)
        msg = (f"{head}: fly it {1.0 / s:.2f} times slower: speed_m_s <= {s * speed:.2f}, "
               f"takeoff.climb_speed_m_s <= {s * mission.climb_speed_m_s:.2f}, "
               f"limits.max_accel_m_s2 <= {s * s * lim.max_accel_m_s2:.2f}, "
               f"limits.max_jerk_m_s3 <= {s ** 3 * lim.max_jerk_m_s3:.2f}")
    err: Exception = mission.error(_segment_key(mission, f.phase, f.waypoint_index), msg)
    return err
