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

The hot path works on plain floats (numpy's per-call overhead dominates on 3-vectors;
arrays are slower than tuples for a 13-element state): ``rk4_step_flat`` is RK4 written
out element by element, about 6 us a step, and ``rk4_step`` wraps it in a PlantState
(about 10 us; bench/bench_physics.py times both against the generator form they replaced).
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


Flat = tuple[float, ...]     # p(0-2) v(3-5) q(6-9) w(10-12), plain floats
Vec3 = tuple[float, float, float]
Rotor = tuple[float, float, float, float]


def _flat_consts(c: _Consts) -> tuple[float, ...]:
    """The constants :func:`_dflat` reads, in one tuple (one unpack, no attribute look-ups)."""
    return (c.thrust_sign, c.m, c.k1, c.k2, c.k3, c.g_world, c.ix, c.iy, c.iz, c.ir,
            c.k4, c.k5, c.k6)


_FLAT_CACHE: dict[int, tuple[_Consts, tuple[float, ...]]] = {}


def _flat_of(c: _Consts) -> tuple[float, ...]:
    hit = _FLAT_CACHE.get(id(c))
    if hit is not None and hit[0] is c:
        return hit[1]
    k = _flat_consts(c)
    if len(_FLAT_CACHE) > 64:
        _FLAT_CACHE.clear()
    _FLAT_CACHE[id(c)] = (c, k)
    return k


def _dflat(vx: float, vy: float, vz: float, qw: float, qx: float, qy: float, qz: float,
           wx: float, wy: float, wz: float, T: float, mx: float, my: float, mz: float,
           omega_g: float, f: Vec3, t_ext: Vec3, k: tuple[float, ...]
           ) -> tuple[float, ...]:
    """:func:`_deriv` on unpacked floats, the same operations in the same order (so the
    same floats); the position is not needed. Returns (a, q_dot, w_dot): 10 floats (the
    position's derivative is the velocity given)."""
    thrust_sign, m, k1, k2, k3, g_world, ix, iy, iz, ir, k4, k5, k6 = k
    bx = 2.0 * (qx * qz + qw * qy)
    by = 2.0 * (qy * qz - qw * qx)
    bz = 1.0 - 2.0 * (qx * qx + qy * qy)
    tf = thrust_sign * T
    ax = (tf * bx - k1 * vx + f[0]) / m
    ay = (tf * by - k2 * vy + f[1]) / m
    az = (tf * bz - k3 * vz + f[2]) / m + g_world
    dqw = -0.5 * (qx * wx + qy * wy + qz * wz)
    dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
    dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
    dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
    cx = (iz - iy) * wy * wz
    cy = (ix - iz) * wz * wx
    cz = (iy - ix) * wx * wy
    hg = ir * omega_g
    gx = hg * wy
    gy = -hg * wx
    if k4 or k5 or k6:
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        roll = math.atan2(2.0 * (qw * qx + qy * qz), n2 - 2.0 * (qx * qx + qy * qy))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (qw * qy - qz * qx) / n2)))
        ed = frames.euler_rates_from_body_rates(roll, pitch, (wx, wy, wz))
        dx, dy, dz = k4 * ed[0], k5 * ed[1], k6 * ed[2]
    else:
        dx = dy = dz = 0.0
    return (ax, ay, az, dqw, dqx, dqy, dqz,
            (mx - cx - gx - dx + t_ext[0]) / ix,
            (my - cy - gy - dy + t_ext[1]) / iy,
            (mz - cz - dz + t_ext[2]) / iz)


def _rk4(s0: Flat, dt: float, wrenches: tuple[Wrench, Wrench, Wrench], f: Vec3,
         t_ext: Vec3, c: _Consts) -> Flat:
    """Classical RK4; ``wrenches`` gives (T, Mx, My, Mz, Omega_G) at t0, t0+dt/2, t0+dt.

    Written out on floats (no per-element generators, no arrays): each stage state is
    ``s0 + a k`` element by element and the result ``s0 + dt/6 (k1 + 2 k2 + 2 k3 + k4)``,
    the operations of the textbook form in its order, so the floats are those of the
    vectorised form (bench/physics_reference.py keeps it; tests/unit/test_model.py compares).
    The stages' positions are not computed: nothing reads them."""
    k = _flat_of(c)
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s0
    w0, wh, w1 = wrenches
    (a1x, a1y, a1z, q1w, q1x, q1y, q1z, d1x, d1y, d1z) = _dflat(
        vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, *w0, f, t_ext, k)
    h = 0.5 * dt
    v2x, v2y, v2z = vx + h * a1x, vy + h * a1y, vz + h * a1z
    (a2x, a2y, a2z, q2w, q2x, q2y, q2z, d2x, d2y, d2z) = _dflat(
        v2x, v2y, v2z, qw + h * q1w, qx + h * q1x, qy + h * q1y, qz + h * q1z,
        wx + h * d1x, wy + h * d1y, wz + h * d1z, *wh, f, t_ext, k)
    v3x, v3y, v3z = vx + h * a2x, vy + h * a2y, vz + h * a2z
    (a3x, a3y, a3z, q3w, q3x, q3y, q3z, d3x, d3y, d3z) = _dflat(
        v3x, v3y, v3z, qw + h * q2w, qx + h * q2x, qy + h * q2y, qz + h * q2z,
        wx + h * d2x, wy + h * d2y, wz + h * d2z, *wh, f, t_ext, k)
    v4x, v4y, v4z = vx + dt * a3x, vy + dt * a3y, vz + dt * a3z
    (a4x, a4y, a4z, q4w, q4x, q4y, q4z, d4x, d4y, d4z) = _dflat(
        v4x, v4y, v4z, qw + dt * q3w, qx + dt * q3x, qy + dt * q3y, qz + dt * q3z,
        wx + dt * d3x, wy + dt * d3y, wz + dt * d3z, *w1, f, t_ext, k)
    h6 = dt / 6.0
    return (px + h6 * (vx + 2.0 * v2x + 2.0 * v3x + v4x),
            py + h6 * (vy + 2.0 * v2y + 2.0 * v3y + v4y),
            pz + h6 * (vz + 2.0 * v2z + 2.0 * v3z + v4z),
            vx + h6 * (a1x + 2.0 * a2x + 2.0 * a3x + a4x),
            vy + h6 * (a1y + 2.0 * a2y + 2.0 * a3y + a4y),
            vz + h6 * (a1z + 2.0 * a2z + 2.0 * a3z + a4z),
            qw + h6 * (q1w + 2.0 * q2w + 2.0 * q3w + q4w),
            qx + h6 * (q1x + 2.0 * q2x + 2.0 * q3x + q4x),
            qy + h6 * (q1y + 2.0 * q2y + 2.0 * q3y + q4y),
            qz + h6 * (q1z + 2.0 * q2z + 2.0 * q3z + q4z),
            wx + h6 * (d1x + 2.0 * d2x + 2.0 * d3x + d4x),
            wy + h6 * (d1y + 2.0 * d2y + 2.0 * d3y + d4y),
            wz + h6 * (d1z + 2.0 * d2z + 2.0 * d3z + d4z))


def _normalised(s: Flat) -> Flat:
    """``s`` with its quaternion renormalised; FloatingPointError when it is not finite."""
    px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if not (n > 0.0 and math.isfinite(n)):
        raise FloatingPointError("plant state became non-finite")
    return (px, py, pz, vx, vy, vz, qw / n, qx / n, qy / n, qz / n, wx, wy, wz)


def _pack(s: Flat, rotor: Sequence[float]) -> PlantState:
    n = _normalised(s)
    return PlantState(p=np.array(n[0:3]), v=np.array(n[3:6]), q=np.array(n[6:10]),
                      w=np.array(n[10:13]), rotor=np.array(rotor, dtype=float))


def _unpack(state: PlantState) -> Flat:
    return (*state.p.tolist(), *state.v.tolist(), *state.q.tolist(), *state.w.tolist())


def flat_state(state: PlantState) -> tuple[Flat, Rotor]:
    """``state`` as the plain floats :func:`rk4_step_flat` works on: (p, v, q, w) and
    the rotor speeds."""
    r = state.rotor.tolist()
    return _unpack(state), (r[0], r[1], r[2], r[3])


def plant_state(s: Flat, rotor: Sequence[float]) -> PlantState:
    """The :class:`PlantState` of plain floats (the inverse of :func:`flat_state`)."""
    return PlantState(p=np.array(s[0:3]), v=np.array(s[3:6]), q=np.array(s[6:10]),
                      w=np.array(s[10:13]), rotor=np.array(rotor, dtype=float))


def consts_for(airframe: Airframe, frame: str = "ned") -> _Consts:
    """The airframe's constants as :func:`rk4_step_flat` takes them (look up once)."""
    return _consts(airframe, frame)


def rk4_step_flat(s: Flat, rotor: Sequence[float], omega_cmd: Sequence[float], dt: float,
                  c: _Consts, force_world: Vec3 = (0.0, 0.0, 0.0),
                  torque_body: Vec3 = (0.0, 0.0, 0.0)) -> tuple[Flat, Rotor]:
    """:func:`rk4_step` on plain floats, for a caller that steps many times (the mock's
    world): ``s`` is (p, v, q, w) as 13 floats, ``rotor`` the 4 actual rotor speeds,
    ``c`` from :func:`consts_for`; returns the next (s, rotor), the quaternion
    renormalised. The same floats as :func:`rk4_step` (which is this, wrapped)."""
    lo, hi = c.omin, c.omax
    cmd = (min(hi, max(lo, float(omega_cmd[0]))), min(hi, max(lo, float(omega_cmd[1]))),
           min(hi, max(lo, float(omega_cmd[2]))), min(hi, max(lo, float(omega_cmd[3]))))
    rotor_next: Rotor
    if c.tau > 0.0:
        r0, r1, r2, r3 = rotor
        c0, c1, c2, c3 = cmd
        a_half = math.exp(-0.5 * dt / c.tau)
        a_full = a_half * a_half
        rh = (c0 + (r0 - c0) * a_half, c1 + (r1 - c1) * a_half, c2 + (r2 - c2) * a_half,
              c3 + (r3 - c3) * a_half)
        rotor_next = (c0 + (r0 - c0) * a_full, c1 + (r1 - c1) * a_full,
                      c2 + (r2 - c2) * a_full, c3 + (r3 - c3) * a_full)
        wrenches = (_wrench_of(rotor, c), _wrench_of(rh, c), _wrench_of(rotor_next, c))
    else:
        w = _wrench_of(cmd, c)
        wrenches = (w, w, w)
        rotor_next = cmd
    return _normalised(_rk4(s, dt, wrenches, force_world, torque_body, c)), rotor_next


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
    o = omega_cmd.tolist() if isinstance(omega_cmd, np.ndarray) else omega_cmd
    s, rotor = flat_state(state)
    s1, r1 = rk4_step_flat(s, rotor, o, dt, c, _vec3(force_world), _vec3(torque_body))
    return plant_state(s1, r1)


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
