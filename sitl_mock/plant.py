"""The mock's physics: the paper's rigid-body quadrotor in NED, its rotors, its disturbance.

Written for the mock from the paper's equations (docs/math.md §2, §6; paper eqs 3-18),
in PX4's frames only (world NED, body FRD), on plain floats (a step is called 500 times a
second of vehicle time; numpy's per-call overhead would dominate on 3-vectors):

* translation (eq 10, NED): ``m a = -T R e3 + m g e3 - K v + d1``, ``K = diag(k1, k2, k3)``;
* rotation (eqs 14-18, body): ``I w_dot = M - w x (I w) - Mg - Md + d2`` with the
  gyroscopic torque ``Mg = w x (Ir Omega_G e3)``, ``Omega_G = sum_i s_i Omega_i``
  (``s_i`` the spin of rotor i along body +z), and ``Md = diag(k4, k5, k6) eta_dot``,
  ``eta_dot = W^-1 w`` (eq 3, ZYX Euler angles);
* attitude: a unit quaternion (w, x, y, z), body to world, ``q_dot = 1/2 q (x) (0, w)``,
  renormalised after each step;
* rotors (eq 4): rotor i makes ``kt Omega_i^2`` along its axis and the reaction torque
  ``kd Omega_i^2`` about it, speeds saturated to ``[Omega_min, Omega_max]`` and, with a
  motor time constant ``tau > 0``, following the command through a first-order lag
  integrated exactly over the step (``Omega(t) = c + (Omega0 - c) exp(-t / tau)``), so the
  lag is stable for any ``dt``; the wrench at the RK4 stages is the lagged rotors' at
  ``t0``, ``t0 + dt/2`` and ``t0 + dt``;
* integration: classical fixed-step RK4.

The rotor geometry in FRD (:func:`rotor_layout`): ``"x"`` is PX4's quad-X, in the order
and spin of PX4's SITL quad airframes (ROMFS/px4fmu_common/init.d-posix/airframes/
10015_gazebo-classic_iris: ``CA_ROTOR0`` front right ``KM +0.05`` (counter-clockwise seen
from above), ``CA_ROTOR1`` rear left CCW, ``CA_ROTOR2`` front left CW (``KM -0.05``),
``CA_ROTOR3`` rear right CW; positions in FRD, y right); ``"plus"`` is the paper's eq 7:
rotor 1 on the nose, 2 on the right (the paper's z-up ``-y``), 3 on the tail, 4 on the
left, 1/3 CCW. A CCW rotor (spin vector up, ``-z`` in FRD) puts
``+kd Omega^2`` on the body's FRD z axis (PX4 ActuatorEffectivenessRotors::
computeEffectivenessMatrix: ``moment = ct position x axis - ct km axis`` with the axis
``(0, 0, -1)``, and src/modules/control_allocator/module.yaml ``CA_ROTOR${i}_KM``: "a
positive value for a rotor with CCW rotation"); the same cross product gives roll
``-y ct`` and pitch ``x ct``.

``tests/unit/test_mock_plant.py`` checks it against the equations (hover, free fall,
torque response, gyroscopic and drag terms) and against the client's plant on the same
inputs; the operations of each stage are those of the textbook form in its order, so the
two agree to the last bit where they model the same thing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .airframe import Airframe

Vec3 = tuple[float, float, float]
Rotor = tuple[float, float, float, float]
Flat = tuple[float, ...]      # p(0-2) v(3-5) q(6-9) w(10-12), plain floats

_S = math.sqrt(0.5)
#: per rotor (x/d, y/d, spin along FRD +z) in the body frame FRD (x forward, y right)
_LAYOUT_FRD: dict[str, tuple[tuple[float, float, float], ...]] = {
    # PX4 quad-X: 0 front right CCW, 1 rear left CCW, 2 front left CW, 3 rear right CW
    "x": ((_S, _S, -1.0), (-_S, -_S, -1.0), (_S, -_S, 1.0), (-_S, _S, 1.0)),
    # the paper's eq 7: 1 nose CCW, 2 right CW, 3 tail CCW, 4 left CW
    "plus": ((1.0, 0.0, -1.0), (0.0, 1.0, 1.0), (-1.0, 0.0, -1.0), (0.0, -1.0, 1.0)),
}


def rotor_layout(airframe: Airframe) -> tuple[tuple[float, float, float], ...]:
    """Per rotor ``(x_m, y_m, spin)`` in FRD; ``spin`` +1 when the rotor's angular
    velocity points along body +z (down)."""
    d = airframe.arm_length_m
    return tuple((x * d, y * d, s) for x, y, s in _LAYOUT_FRD[airframe.geometry])


def effectiveness(airframe: Airframe) -> tuple[tuple[float, float, float, float], ...]:
    """Rows ``T, Mx, My, Mz`` of ``[T, M] = E Omega^2`` (N, N m; T along body -z):
    roll ``-y_i kt``, pitch ``x_i kt``, yaw ``-s_i kd`` per rotor."""
    kt, kd = airframe.thrust_coeff_n_s2, airframe.drag_coeff_n_m_s2
    lay = rotor_layout(airframe)
    return ((kt, kt, kt, kt),
            tuple(-y * kt for _, y, _ in lay),            # type: ignore[return-value]
            tuple(x * kt for x, _, _ in lay),
            tuple(-s * kd for _, _, s in lay))


class Plant:
    """The airframe's constants, looked up once, and the RK4 step on plain floats."""

    def __init__(self, airframe: Airframe) -> None:
        self.airframe = airframe
        ix, iy, iz = airframe.inertia_kg_m2
        k1, k2, k3 = airframe.translational_drag_n_s_m
        k4, k5, k6 = airframe.rotational_drag_n_m_s
        self._k = (airframe.mass_kg, k1, k2, k3, airframe.gravity_m_s2, ix, iy, iz,
                   airframe.rotor_inertia_kg_m2, k4, k5, k6)
        self._euler_drag = bool(k4 or k5 or k6)
        self.rows = effectiveness(airframe)
        lay = rotor_layout(airframe)
        self.spins = (lay[0][2], lay[1][2], lay[2][2], lay[3][2])
        self.omin = airframe.rotor_speed_min_rad_s
        self.omax = airframe.rotor_speed_max_rad_s
        self.tau = airframe.motor_time_constant_s
        self._lag_dt = math.nan
        self._lag = (1.0, 1.0)

    def wrench(self, o0: float, o1: float, o2: float, o3: float
               ) -> tuple[float, float, float, float, float]:
        """(T, Mx, My, Mz, Omega_G) of rotor speeds (rad/s)."""
        s0, s1, s2, s3 = o0 * o0, o1 * o1, o2 * o2, o3 * o3
        r0, r1, r2, r3 = self.rows
        sp = self.spins
        return (r0[0] * s0 + r0[1] * s1 + r0[2] * s2 + r0[3] * s3,
                r1[0] * s0 + r1[1] * s1 + r1[2] * s2 + r1[3] * s3,
                r2[0] * s0 + r2[1] * s1 + r2[2] * s2 + r2[3] * s3,
                r3[0] * s0 + r3[1] * s1 + r3[2] * s2 + r3[3] * s3,
                sp[0] * o0 + sp[1] * o1 + sp[2] * o2 + sp[3] * o3)

    def derivative(self, s: Sequence[float], rotor: Sequence[float], f: Vec3 = (0.0, 0.0, 0.0),
                   t_ext: Vec3 = (0.0, 0.0, 0.0)) -> Flat:
        """(p_dot, v_dot, q_dot, w_dot) of state ``s`` (13 floats) with the rotors at
        ``rotor`` (no saturation: the vector field itself)."""
        d = self._accel(s[3], s[4], s[5], s[6], s[7], s[8], s[9], s[10], s[11], s[12],
                        *self.wrench(*rotor), f, t_ext)
        return (s[3], s[4], s[5], *d)

    def _accel(self, vx: float, vy: float, vz: float, qw: float, qx: float, qy: float,
               qz: float, wx: float, wy: float, wz: float, T: float, mx: float, my: float,
               mz: float, omega_g: float, f: Vec3, t_ext: Vec3) -> Flat:
        """(v_dot, q_dot, w_dot): 10 floats."""
        m, k1, k2, k3, g, ix, iy, iz, ir, k4, k5, k6 = self._k
        # body z axis in the world (third column of R); thrust along body -z
        bx = 2.0 * (qx * qz + qw * qy)
        by = 2.0 * (qy * qz - qw * qx)
        bz = 1.0 - 2.0 * (qx * qx + qy * qy)
        tf = -1.0 * T
        ax = (tf * bx - k1 * vx + f[0]) / m
        ay = (tf * by - k2 * vy + f[1]) / m
        az = (tf * bz - k3 * vz + f[2]) / m + g
        # w x (I w) (eq 14) and Mg = w x (Ir Omega_G e3) (eqs 16-17)
        cx = (iz - iy) * wy * wz
        cy = (ix - iz) * wz * wx
        cz = (iy - ix) * wx * wy
        hg = ir * omega_g
        gx = hg * wy
        gy = -hg * wx
        if self._euler_drag:
            dx, dy, dz = self._md(qw, qx, qy, qz, wx, wy, wz)
        else:
            dx = dy = dz = 0.0
        return (ax, ay, az,
                -0.5 * (qx * wx + qy * wy + qz * wz),
                0.5 * (qw * wx + qy * wz - qz * wy),
                0.5 * (qw * wy - qx * wz + qz * wx),
                0.5 * (qw * wz + qx * wy - qy * wx),
                (mx - cx - gx - dx + t_ext[0]) / ix,
                (my - cy - gy - dy + t_ext[1]) / iy,
                (mz - cz - dz + t_ext[2]) / iz)

    def _md(self, qw: float, qx: float, qy: float, qz: float, wx: float, wy: float,
            wz: float) -> Vec3:
        """Md = diag(k4, k5, k6) eta_dot, eta_dot = W^-1 w (eqs 3, 18; ZYX angles of q)."""
        k4, k5, k6 = self._k[9:12]
        n2 = qw * qw + qx * qx + qy * qy + qz * qz
        roll = math.atan2(2.0 * (qw * qx + qy * qz), n2 - 2.0 * (qx * qx + qy * qy))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (qw * qy - qz * qx) / n2)))
        sr, cr = math.sin(roll), math.cos(roll)
        cp, tp = math.cos(pitch), math.tan(pitch)
        return (k4 * (wx + sr * tp * wy + cr * tp * wz), k5 * (cr * wy - sr * wz),
                k6 * ((sr * wy + cr * wz) / cp))

    def step(self, s: Flat, rotor: Rotor, omega_cmd: Sequence[float], dt: float,
             f: Vec3 = (0.0, 0.0, 0.0), t_ext: Vec3 = (0.0, 0.0, 0.0)) -> tuple[Flat, Rotor]:
        """One RK4 step of ``dt`` with rotor speed commands ``omega_cmd`` (rad/s, held,
        saturated), the force ``f`` (N, world) and torque ``t_ext`` (N m, body) held;
        returns the next state (quaternion renormalised) and rotor speeds. Raises
        FloatingPointError when the state is no longer finite."""
        lo, hi = self.omin, self.omax
        # min(hi, max(lo, c)) as comparisons: the same picks (ties and NaN included)
        c0, c1, c2, c3 = (float(omega_cmd[0]), float(omega_cmd[1]), float(omega_cmd[2]),
                          float(omega_cmd[3]))
        c0 = c0 if c0 > lo else lo
        c0 = c0 if c0 < hi else hi
        c1 = c1 if c1 > lo else lo
        c1 = c1 if c1 < hi else hi
        c2 = c2 if c2 > lo else lo
        c2 = c2 if c2 < hi else hi
        c3 = c3 if c3 > lo else lo
        c3 = c3 if c3 < hi else hi
        wrench = self.wrench
        if self.tau > 0.0:
            if dt != self._lag_dt:
                a_half = math.exp(-0.5 * dt / self.tau)
                self._lag, self._lag_dt = (a_half, a_half * a_half), dt
            a_half, a_full = self._lag
            r0, r1, r2, r3 = rotor
            w0 = wrench(r0, r1, r2, r3)
            wh = wrench(c0 + (r0 - c0) * a_half, c1 + (r1 - c1) * a_half,
                        c2 + (r2 - c2) * a_half, c3 + (r3 - c3) * a_half)
            nxt: Rotor = (c0 + (r0 - c0) * a_full, c1 + (r1 - c1) * a_full,
                          c2 + (r2 - c2) * a_full, c3 + (r3 - c3) * a_full)
            w1 = wrench(*nxt)
        else:
            nxt = (c0, c1, c2, c3)
            w0 = wh = w1 = wrench(c0, c1, c2, c3)
        # RK4: the four stages' derivatives (v_dot, q_dot, w_dot) from _accel, the rotor
        # wrench at the step's start, middle (twice) and end (the lag's exact solution)
        accel = self._accel
        px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = s
        h = 0.5 * dt
        a1x, a1y, a1z, q1w, q1x, q1y, q1z, d1x, d1y, d1z = accel(
            vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, *w0, f, t_ext)
        v2x, v2y, v2z = vx + h * a1x, vy + h * a1y, vz + h * a1z
        a2x, a2y, a2z, q2w, q2x, q2y, q2z, d2x, d2y, d2z = accel(
            v2x, v2y, v2z, qw + h * q1w, qx + h * q1x, qy + h * q1y, qz + h * q1z,
            wx + h * d1x, wy + h * d1y, wz + h * d1z, *wh, f, t_ext)
        v3x, v3y, v3z = vx + h * a2x, vy + h * a2y, vz + h * a2z
        a3x, a3y, a3z, q3w, q3x, q3y, q3z, d3x, d3y, d3z = accel(
            v3x, v3y, v3z, qw + h * q2w, qx + h * q2x, qy + h * q2y, qz + h * q2z,
            wx + h * d2x, wy + h * d2y, wz + h * d2z, *wh, f, t_ext)
        v4x, v4y, v4z = vx + dt * a3x, vy + dt * a3y, vz + dt * a3z
        a4x, a4y, a4z, q4w, q4x, q4y, q4z, d4x, d4y, d4z = accel(
            v4x, v4y, v4z, qw + dt * q3w, qx + dt * q3x, qy + dt * q3y, qz + dt * q3z,
            wx + dt * d3x, wy + dt * d3y, wz + dt * d3z, *w1, f, t_ext)
        h6 = dt / 6.0
        nw = qw + h6 * (q1w + 2.0 * q2w + 2.0 * q3w + q4w)
        nx = qx + h6 * (q1x + 2.0 * q2x + 2.0 * q3x + q4x)
        ny = qy + h6 * (q1y + 2.0 * q2y + 2.0 * q3y + q4y)
        nz = qz + h6 * (q1z + 2.0 * q2z + 2.0 * q3z + q4z)
        n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
        if not (n > 0.0 and math.isfinite(n)):
            raise FloatingPointError("plant state became non-finite")
        return ((px + h6 * (vx + 2.0 * v2x + 2.0 * v3x + v4x),
                 py + h6 * (vy + 2.0 * v2y + 2.0 * v3y + v4y),
                 pz + h6 * (vz + 2.0 * v2z + 2.0 * v3z + v4z),
                 vx + h6 * (a1x + 2.0 * a2x + 2.0 * a3x + a4x),
                 vy + h6 * (a1y + 2.0 * a2y + 2.0 * a3y + a4y),
                 vz + h6 * (a1z + 2.0 * a2z + 2.0 * a3z + a4z),
                 nw / n, nx / n, ny / n, nz / n,
                 wx + h6 * (d1x + 2.0 * d2x + 2.0 * d3x + d4x),
                 wy + h6 * (d1y + 2.0 * d2y + 2.0 * d3y + d4y),
                 wz + h6 * (d1z + 2.0 * d2z + 2.0 * d3z + d4z))), nxt


# ------------------------------------------------------------------ the paper's disturbance

#: the paper's section 4.1: d1 = 0.25 [1 1 1] + U(-0.05, 0.05)^3 N for 0 <= t < 5 s (world
#: frame), d2 = 0.1 [1 1 1] + U(-0.05, 0.05)^3 N m for 5 <= t < 10 s (body frame), zero
#: otherwise; stated in the paper's z-up frames
D1_STATIC_N = 0.25
D2_STATIC_N_M = 0.1
NOISE_HALF_WIDTH = 0.05
D1_WINDOW_S = (0.0, 5.0)
D2_WINDOW_S = (5.0, 10.0)


class PaperDisturbance:
    """d1 (N, world NED) and d2 (N m, body FRD) at the experiment's time ``t``.

    The uniform part is drawn afresh at every call inside its window (three values from
    ``rng.uniform``, the paper's noise per axis); the paper's z-up vectors are turned to
    NED/FRD taking its x as north (forward): (x, y, z) -> (x, -y, -z)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self._rng = rng

    def _draw(self, static: float) -> Vec3:
        a, b, c = self._rng.uniform(-NOISE_HALF_WIDTH, NOISE_HALF_WIDTH, 3).tolist()
        return (static + a, -(static + b), -(static + c))

    def force(self, t: float) -> Vec3:
        return self._draw(D1_STATIC_N) if D1_WINDOW_S[0] <= t < D1_WINDOW_S[1] \
            else (0.0, 0.0, 0.0)

    def torque(self, t: float) -> Vec3:
        return self._draw(D2_STATIC_N_M) if D2_WINDOW_S[0] <= t < D2_WINDOW_S[1] \
            else (0.0, 0.0, 0.0)
