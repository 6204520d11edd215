"""The paper's nonlinear quadrotor plant (docs/math.md §2; paper eqs 4-18) and a fixed-step RK4.

Two frames (docs/contracts.md):

* ``"zup"``, the paper's: world z up, body z up, ``m a = T R e3 - m g e3 - K v + d1``
  (eq 10);
* ``"ned"``, PX4's: world NED, body FRD, ``m a = -T R e3 + m g e3 - K v + d1``.

Rotational dynamics are the same body-frame equations in both (eqs 14-18):
``I w_dot = M - w x (I w) - Mg - Md + d2`` with ``Mg = w x (Ir Omega_G e3)`` and
``Md = diag(k4, k5, k6) eta_dot``, ``eta_dot = W^-1 w`` (eq 3). ``Omega_G = sum_i s_i
Omega_i`` with ``s_i`` the spin sense of rotor i along body +z (``mixer.rotor_layout``):
the paper's printed ``Omega_G`` lost its signs; for "plus" in z-up this is
``O1 - O2 + O3 - O4``, the ``(-1)^(i+1)`` of eq 16, consistent with the yaw row of eq 7.

Attitude is a unit quaternion (w, x, y, z) rotating body vectors into the world frame,
renormalised after each step; Euler angles (ZYX) come from ``frames.quat_to_euler``.
Rotor speeds are saturated to ``[Omega_min, Omega_max]``; when the airframe has a motor
time constant ``tau > 0`` the actual speeds follow the command through a first-order lag,
integrated exactly over the step (``Omega(t) = c + (Omega0 - c) exp(-t / tau)``), so the
lag stays stable for any ``dt``.

The hot path works on plain floats (numpy's per-call overhead dominates on 3-vectors):
``rk4_step`` costs about 20 us (bench/bench_core.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .. import frames
from ..paramtypes import Airframe
from .mixer import _mixer_rows, check_frame, rotor_layout

FloatArray = NDArray[np.float64]
VecLike = Sequence[float] | FloatArray | float
Wrench = tuple[float, float, float, float, float]   # T, Mx, My, Mz, Omega_G


@dataclass(frozen=True)
class PlantState:
    """Full plant state; arrays are never modified in place by this package."""

    p: FloatArray       # (3,) position, world frame, m
    v: FloatArray       # (3,) velocity, world frame, m/s
    q: FloatArray       # (4,) attitude quaternion (w, x, y, z), body -> world
    w: FloatArray       # (3,) body angular rate, rad/s
    rotor: FloatArray   # (4,) actual rotor speeds, rad/s (motor lag state)

    def euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in rad, ZYX (frames.quat_to_euler)."""
        return frames.quat_to_euler(self.q.tolist())

    def R(self) -> FloatArray:
        """Rotation matrix body -> world (``v_world = R @ v_body``)."""
        return frames.quat_to_matrix(self.q.tolist())

    def euler_rates(self) -> tuple[float, float, float]:
        """eta_dot = W^-1 w (eq 3), rad/s."""
        roll, pitch, _ = self.euler()
        return frames.euler_rates_from_body_rates(roll, pitch, self.w.tolist())


@dataclass(frozen=True)
class _Consts:
    m: float
    g_world: float          # +/- g on world z (zup: -g, ned: +g)
    thrust_sign: float      # thrust along +z_body (zup) or -z_body (ned)
    ix: float
    iy: float
    iz: float
    k1: float
    k2: float
    k3: float
    k4: float
    k5: float
    k6: float
    ir: float
    tau: float
    rows: tuple[tuple[float, ...], ...]
    spins: tuple[float, float, float, float]
    omin: float
    omax: float


_CONST_CACHE: dict[tuple[int, str], tuple[Airframe, _Consts]] = {}


def _consts(airframe: Airframe, frame: str) -> _Consts:
    key = (id(airframe), frame)
    hit = _CONST_CACHE.get(key)
    if hit is not None and hit[0] is airframe:
        return hit[1]
    check_frame(frame)
    layout = rotor_layout(airframe, frame)
    ix, iy, iz = airframe.inertia_kg_m2
    k1, k2, k3 = airframe.translational_drag_n_s_m
    k4, k5, k6 = airframe.rotational_drag_n_m_s
    c = _Consts(
        m=airframe.mass_kg,
        g_world=(-airframe.gravity_m_s2 if frame == "zup" else airframe.gravity_m_s2),
        thrust_sign=(1.0 if frame == "zup" else -1.0),
        ix=ix, iy=iy, iz=iz, k1=k1, k2=k2, k3=k3, k4=k4, k5=k5, k6=k6,
        ir=airframe.rotor_inertia_kg_m2,
        tau=airframe.motor_time_constant_s,
        rows=_mixer_rows(airframe, frame),
        spins=(layout[0][2], layout[1][2], layout[2][2], layout[3][2]),
        omin=airframe.rotor_speed_min_rad_s,
        omax=airframe.rotor_speed_max_rad_s,
    )
    if len(_CONST_CACHE) > 64:
        _CONST_CACHE.clear()
    _CONST_CACHE[key] = (airframe, c)
    return c


def hover_omega(airframe: Airframe) -> FloatArray:
    """Rotor speeds (4,) at hover: each rotor carries a quarter of the weight (eq 5)."""
    return np.full(4, airframe.hover_rotor_speed_rad_s)


def hover_state(airframe: Airframe, p: Sequence[float] = (0.0, 0.0, 0.0), yaw: float = 0.0,
                frame: str = "ned") -> PlantState:
    """Level hover at ``p`` (world, m) with heading ``yaw`` (rad), rotors at hover speed."""
    check_frame(frame)
    return PlantState(p=np.array([float(x) for x in p]), v=np.zeros(3),
                      q=np.array(frames.euler_to_quat(0.0, 0.0, yaw)), w=np.zeros(3),
                      rotor=hover_omega(airframe))


def _vec3(x: VecLike | None) -> tuple[float, float, float]:
    if x is None:
        return (0.0, 0.0, 0.0)
    if isinstance(x, (int, float)):
        f = float(x)
        return (f, f, f)
    if isinstance(x, np.ndarray):
        a, b, c = x.tolist()
        return (a, b, c)
    return (float(x[0]), float(x[1]), float(x[2]))


# State tuple layout: p(0-2) v(3-5) q(6-9) w(10-12).
def _deriv(s: Sequence[float], T: float, mx: float, my: float, mz: float, omega_g: float,
           f: tuple[float, float, float], t_ext: tuple[float, float, float], c: _Consts
           ) -> tuple[float, ...]:
    _, _, _, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
    # Body z axis in world coordinates (third column of R).
    bx = 2.0 * (qx * qz + qw * qy)
    by = 2.0 * (qy * qz - qw * qx)
    bz = 1.0 - 2.0 * (qx * qx + qy * qy)
    tf = c.thrust_sign * T
    m = c.m
    ax = (tf * bx - c.k1 * vx + f[0]) / m
    ay = (tf * by - c.k2 * vy + f[1]) / m
    az = (tf * bz - c.k3 * vz + f[2]) / m + c.g_world
    # q_dot = 1/2 q (x) (0, w)
    dqw = -0.5 * (qx * wx + qy * wy + qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    ix, iy, iz = c.ix, c.iy, c.iz
    # w x (I w)  (eq 14)
    cx = (iz - iy) * wy * wz
    cy = (ix - iz) * wz * wx
    cz = (iy - ix) * wx * wy
    # Mg = w x (Ir Omega_G e3)  (eqs 16-17)
    hg = c.ir * omega_g
    gx = hg * wy
    gy = -hg * wx
    # Md = diag(k4, k5, k6) eta_dot  (eq 18)
    if c.k4 or c.k5 or c.k6:
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        roll = math.atan2(2.0 * (qw * qx + qy * qz), n2 - 2.0 * (qx * qx + qy * qy))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (qw * qy - qz * qx) / n2)))
        ed = frames.euler_rates_from_body_rates(roll, pitch, (wx, wy, wz))
        dx, dy, dz = c.k4 * ed[0], c.k5 * ed[1], c.k6 * ed[2]
    else:
        dx = dy = dz = 0.0
    dwx = (mx - cx - gx - dx + t_ext[0]) / ix
    dwy = (my - cy - gy - dy + t_ext[1]) / iy
    dwz = (mz - cz - dz + t_ext[2]) / iz
    return (vx, vy, vz, ax, ay, az, dqw, dqx, dqy, dqz, dwx, dwy, dwz)


def _wrench_of(rotor: Sequence[float], c: _Consts) -> Wrench:
    o0, o1, o2, o3 = rotor
    s0, s1, s2, s3 = o0 * o0, o1 * o1, o2 * o2, o3 * o3
    r0, r1, r2, r3 = c.rows
    sp = c.spins
    return (r0[0] * s0 + r0[1] * s1 + r0[2] * s2 + r0[3] * s3,
            r1[0] * s0 + r1[1] * s1 + r1[2] * s2 + r1[3] * s3,
            r2[0] * s0 + r2[1] * s1 + r2[2] * s2 + r2[3] * s3,
            r3[0] * s0 + r3[1] * s1 + r3[2] * s2 + r3[3] * s3,
            sp[0] * o0 + sp[1] * o1 + sp[2] * o2 + sp[3] * o3)


def _axpy(a: float, x: Sequence[float], y: Sequence[float]) -> tuple[float, ...]:
    return tuple(yi + a * xi for xi, yi in zip(x, y, strict=True))


def _rk4(s0: tuple[float, ...], dt: float, wrenches: tuple[Wrench, Wrench, Wrench],
         f: tuple[float, float, float], t_ext: tuple[float, float, float], c: _Consts
         ) -> tuple[float, ...]:
    """Classical RK4; ``wrenches`` gives (T, Mx, My, Mz, Omega_G) at t0, t0+dt/2, t0+dt."""
    w0, wh, w1 = wrenches
    k1 = _deriv(s0, *w0, f, t_ext, c)
    k2 = _deriv(_axpy(0.5 * dt, k1, s0), *wh, f, t_ext, c)
    k3 = _deriv(_axpy(0.5 * dt, k2, s0), *wh, f, t_ext, c)
    k4 = _deriv(_axpy(dt, k3, s0), *w1, f, t_ext, c)
    h6 = dt / 6.0
    return tuple(s + h6 * (a + 2.0 * b + 2.0 * cc + d)
                 for s, a, b, cc, d in zip(s0, k1, k2, k3, k4, strict=True))


def _pack(s: tuple[float, ...], rotor: Sequence[float]) -> PlantState:
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if not (n > 0.0 and math.isfinite(n)):
        raise FloatingPointError("plant state became non-finite")
    return PlantState(p=np.array(s[0:3]), v=np.array(s[3:6]),
                      q=np.array((qw / n, qx / n, qy / n, qz / n)),
                      w=np.array(s[10:13]), rotor=np.array(rotor, dtype=float))


def _unpack(state: PlantState) -> tuple[float, ...]:
    return (*state.p.tolist(), *state.v.tolist(), *state.q.tolist(), *state.w.tolist())


def rk4_step(state: PlantState, omega_cmd: Sequence[float] | FloatArray, dt: float,
             airframe: Airframe, frame: str = "ned", force_world: VecLike | None = 0.0,
             torque_body: VecLike | None = 0.0) -> PlantState:
    """Advance the plant by one fixed RK4 step of ``dt`` seconds; pure.

    ``omega_cmd`` (4,) rad/s is saturated to the airframe's rotor speed range and held
    over the step; with a motor time constant the actual speeds lag behind it.
    ``force_world`` (N, world frame) and ``torque_body`` (N m, body frame) are external
    disturbances (d1, d2 of eq 10 and 14) held over the step.
    """
    c = _consts(airframe, frame)
    lo, hi = c.omin, c.omax
    o = omega_cmd.tolist() if isinstance(omega_cmd, np.ndarray) else omega_cmd
    cmd = (min(hi, max(lo, float(o[0]))), min(hi, max(lo, float(o[1]))),
           min(hi, max(lo, float(o[2]))), min(hi, max(lo, float(o[3]))))
    if c.tau > 0.0:
        r0 = state.rotor.tolist()
        a_half = math.exp(-0.5 * dt / c.tau)
        a_full = a_half * a_half
        rh = tuple(ci + (ri - ci) * a_half for ci, ri in zip(cmd, r0, strict=True))
        r1 = tuple(ci + (ri - ci) * a_full for ci, ri in zip(cmd, r0, strict=True))
        wrenches = (_wrench_of(r0, c), _wrench_of(rh, c), _wrench_of(r1, c))
        rotor_next: Sequence[float] = r1
    else:
        w = _wrench_of(cmd, c)
        wrenches = (w, w, w)
        rotor_next = cmd
    s1 = _rk4(_unpack(state), dt, wrenches, _vec3(force_world), _vec3(torque_body), c)
    return _pack(s1, rotor_next)


def rk4_step_wrench(state: PlantState, thrust_n: float, moment_body: VecLike, dt: float,
                    airframe: Airframe, frame: str = "ned",
                    force_world: VecLike | None = 0.0, torque_body: VecLike | None = 0.0
                    ) -> PlantState:
    """One RK4 step with ideal actuators: thrust (N) and body torque (N m) applied as given.

    No rotor model, no saturation (the thrust may even be negative); the rotor speeds of
    ``state`` are kept and only enter the gyroscopic term. For replications that ask
    for unlimited actuators.
    """
    c = _consts(airframe, frame)
    mx, my, mz = _vec3(moment_body)
    r = state.rotor.tolist()
    omega_g = sum(s * o for s, o in zip(c.spins, r, strict=True))
    w: Wrench = (float(thrust_n), mx, my, mz, omega_g)
    s1 = _rk4(_unpack(state), dt, (w, w, w), _vec3(force_world), _vec3(torque_body), c)
    return _pack(s1, r)


def state_derivative(state: PlantState, omega: Sequence[float] | FloatArray,
                     airframe: Airframe, frame: str = "ned",
                     force_world: VecLike | None = 0.0, torque_body: VecLike | None = 0.0
                     ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """(p_dot, v_dot, q_dot, w_dot) at ``state`` with rotors spinning at ``omega`` (rad/s).

    No saturation is applied: this is the vector field itself, for tests and analysis.
    """
    c = _consts(airframe, frame)
    o = [float(x) for x in omega]
    d = _deriv(_unpack(state), *_wrench_of(o, c), _vec3(force_world), _vec3(torque_body), c)
    return np.array(d[0:3]), np.array(d[3:6]), np.array(d[6:10]), np.array(d[10:13])


def gyroscopic_torque(airframe: Airframe, w_body: Sequence[float] | FloatArray,
                      rotor: Sequence[float] | FloatArray, frame: str = "ned") -> FloatArray:
    """Mg = w x (Ir Omega_G e3) (eqs 16-17), N m, body frame; zero when Ir = 0."""
    c = _consts(airframe, frame)
    omega_g = sum(s * float(o) for s, o in zip(c.spins, rotor, strict=True))
    hg = c.ir * omega_g
    wx, wy, _ = (float(x) for x in w_body)
    return np.array((hg * wy, -hg * wx, 0.0))


def thrust_and_torque(airframe: Airframe, rotor: Sequence[float] | FloatArray,
                      frame: str = "ned") -> tuple[float, FloatArray]:
    """Collective thrust (N) and body torque (N m) of actual rotor speeds (rad/s)."""
    c = _consts(airframe, frame)
    T, mx, my, mz, _ = _wrench_of([float(x) for x in rotor], c)
    return T, np.array((mx, my, mz))
