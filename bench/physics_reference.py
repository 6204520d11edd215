"""A frozen copy of the mock's physics as it was before the speed-up (commit d8b4f39):
``ibsmc_offboard.model.plant.rk4_step`` (its ``_deriv``, ``_axpy``, ``_rk4``, ``_pack``)
and ``sitl_mock.world.World``, verbatim but for the names.

:mod:`bench.bench_physics` times it against the code in use, and
``tests/unit/test_model.py`` / ``tests/unit/test_mock_core.py`` check that the code in use gives
the same floats, bit for bit, step after step. Not used by anything else; do not "fix"
it: it is the record of what the physics computed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from ibsmc_offboard import frames
from ibsmc_offboard.model import PaperDisturbance, PlantState
from ibsmc_offboard.model.plant import FloatArray, VecLike, Wrench, _Consts, _consts, _vec3
from ibsmc_offboard.params import Airframe
from sitl_mock.world import Noise, NoiseStreams, WindConfig

Vec3 = tuple[float, float, float]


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


def ref_rk4_step(state: PlantState, omega_cmd: Sequence[float] | FloatArray, dt: float,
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


def reference_world(airframe: Airframe, dt: float, seed: int, **kw: object
                    ) -> ReferenceWorld:
    """The frozen world drawing from the streams the mock's World draws from now
    (sitl_mock.world.NoiseStreams: turbulence and the paper's disturbances apart; the
    frozen code drew both from one generator): the physics compared, not the seeding."""
    streams = NoiseStreams(seed)
    w = ReferenceWorld(airframe, dt, streams.rngs["gust"], **kw)  # type: ignore[arg-type]
    w.noise = streams.gust
    if w.paper is not None:
        w.paper = PaperDisturbance(streams.rngs["paper"], frame="ned")
    return w


class ReferenceWorld:
    """sitl_mock.world.World as of d8b4f39 (the timing and the results to match); one
    change since, as World: the turbulence steps while resting too (its stream drawn on
    vehicle time alone)."""

    def __init__(self, airframe: Airframe, dt: float, rng: np.random.Generator,
                 wind: WindConfig | None = None, paper_disturbances: bool = False,
                 yaw0: float = 0.0) -> None:
        self.airframe = airframe
        self.dt = dt
        self.noise = Noise(rng)
        self.wind = wind or WindConfig()
        k = airframe.translational_drag_n_s_m
        self._k_wind = k if any(k) else (self.wind.wind_drag_n_s_m,) * 3
        self._gust = [0.0, 0.0, 0.0]
        self._has_wind = any(self.wind.wind_ned_m_s) or self.wind.gust_sigma_m_s > 0.0
        self.paper = PaperDisturbance(rng, frame="ned") if paper_disturbances else None
        self.paper_t0: float | None = None       # set when the experiment clock starts
        cy, sy = math.cos(yaw0 / 2.0), math.sin(yaw0 / 2.0)
        self.state = PlantState(p=np.zeros(3), v=np.zeros(3), q=np.array((cy, 0.0, 0.0, sy)),
                                w=np.zeros(3), rotor=np.zeros(4))
        self.on_ground = True
        self.resting = True
        self.steps = 0
        self.skipped_steps = 0
        self.resets = 0
        self.weight_n = airframe.weight_n
        self._kt = airframe.thrust_coeff_n_s2
        # the acceleration over the last step (world, m/s^2), for the IMU and estimator
        self.accel_ned: Vec3 = (0.0, 0.0, 0.0)
        self.motor_eff = [1.0, 1.0, 1.0, 1.0]
        self._motor_scale: list[float] | None = None
        self.gusts: list[tuple[float, float, Vec3]] = []      # (start, length, peak NED)

    # ------------------------------------------------------------------------ faults

    def set_motor_efficiency(self, index: int, eff: float) -> None:
        """Rotor ``index`` makes ``eff`` (0..1) of its thrust from now on."""
        self.motor_eff[index] = min(1.0, max(0.0, float(eff)))
        scale = [math.sqrt(e) for e in self.motor_eff]
        self._motor_scale = None if all(x == 1.0 for x in scale) else scale

    def add_gust(self, t0: float, length_s: float, peak_ned_m_s: Vec3) -> None:
        """A discrete 1-cosine gust: ``peak/2 (1 - cos(2 pi (t - t0) / length))``."""
        self.gusts.append((t0, max(length_s, 1e-3), peak_ned_m_s))
        self._has_wind = True

    def set_wind(self, *, wind_ned_m_s: Vec3 | None = None,
                 gust_sigma_m_s: float | None = None) -> None:
        w = self.wind
        if wind_ned_m_s is not None:
            w = replace(w, wind_ned_m_s=wind_ned_m_s)
        if gust_sigma_m_s is not None:
            w = replace(w, gust_sigma_m_s=gust_sigma_m_s)
        self.wind = w
        self._has_wind = any(w.wind_ned_m_s) or w.gust_sigma_m_s > 0.0 or bool(self.gusts)

    def gust_now(self, t: float) -> Vec3:
        gx = gy = gz = 0.0
        keep = []
        for t0, length, peak in self.gusts:
            tau = t - t0
            if tau > length:
                continue
            keep.append((t0, length, peak))
            if tau >= 0.0:
                f = 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / length))
                gx, gy, gz = gx + f * peak[0], gy + f * peak[1], gz + f * peak[2]
        if len(keep) != len(self.gusts):
            self.gusts = keep
            if not keep:
                self.set_wind()
        return gx, gy, gz

    # ------------------------------------------------------------------ disturbances

    def _gust_step(self) -> None:
        """The turbulence one step on (first order, sigma ``gust_sigma_m_s``): every step,
        resting or not, so that its stream is drawn on vehicle time alone."""
        w = self.wind
        a = math.exp(-self.dt / w.gust_tau_s)
        b = w.gust_sigma_m_s * math.sqrt(1.0 - a * a)
        g = self._gust
        g[0] = a * g[0] + b * self.noise.normal()
        g[1] = a * g[1] + b * self.noise.normal()
        g[2] = a * g[2] + 0.5 * b * self.noise.normal()

    def _external(self, t: float) -> tuple[Vec3, Vec3]:
        fx = fy = fz = 0.0
        tx = ty = tz = 0.0
        if self._has_wind:
            w = self.wind
            if w.gust_sigma_m_s > 0.0:
                self._gust_step()
            kx, ky, kz = self._k_wind
            dx, dy, dz = self.gust_now(t) if self.gusts else (0.0, 0.0, 0.0)
            fx = kx * (w.wind_ned_m_s[0] + self._gust[0] + dx)
            fy = ky * (w.wind_ned_m_s[1] + self._gust[1] + dy)
            fz = kz * (w.wind_ned_m_s[2] + self._gust[2] + dz)
        if self.paper is not None and self.paper_t0 is not None:
            tp = t - self.paper_t0
            d1 = self.paper.force(tp).tolist()
            d2 = self.paper.torque(tp).tolist()
            fx, fy, fz = fx + d1[0], fy + d1[1], fz + d1[2]
            tx, ty, tz = d2[0], d2[1], d2[2]
        return (fx, fy, fz), (tx, ty, tz)

    # ---------------------------------------------------------------------- stepping

    def step(self, omega_cmd: Sequence[float], t: float) -> None:
        """Advance by ``dt`` with rotor speed commands ``omega_cmd`` (rad/s) held."""
        self.steps += 1
        s = self.state
        if self.resting and max(omega_cmd) <= 0.0 \
                and (self.paper is None or self.paper_t0 is None):
            if s.rotor.any() and float(s.rotor.max()) < 1.0:
                # the motor lag decays forever: a rotor below 1 rad/s has stopped
                s = self.state = PlantState(p=s.p, v=s.v, q=s.q, w=s.w, rotor=np.zeros(4))
            if not s.rotor.any():
                self.skipped_steps += 1
                if self.wind.gust_sigma_m_s > 0.0:
                    self._gust_step()    # drawn on vehicle time alone
                self.accel_ned = (0.0, 0.0, 0.0)
                return
        force, torque = self._external(t)
        if self.on_ground:
            # the ground carries the horizontal wind force while the vehicle rests
            thrust = self._kt * sum(o * o for o in s.rotor.tolist())
            if thrust < self.weight_n:
                force = (0.0, 0.0, force[2])
        v0 = s.v.tolist()
        if self._motor_scale is not None:
            omega_cmd = [o * k for o, k in zip(omega_cmd, self._motor_scale, strict=True)]
        try:
            s = ref_rk4_step(s, omega_cmd, self.dt, self.airframe, "ned", force, torque)
        except (FloatingPointError, ValueError, OverflowError):
            # never crash: put the vehicle back on the ground at rest and count it
            self.resets += 1
            self.state = PlantState(p=np.array((s.p[0], s.p[1], 0.0)), v=np.zeros(3),
                                    q=np.array((1.0, 0.0, 0.0, 0.0)), w=np.zeros(3),
                                    rotor=np.zeros(4))
            self.on_ground = self.resting = True
            return
        p = s.p.tolist()
        if p[2] >= 0.0:
            s = self._ground(s, p)
        else:
            self.on_ground = self.resting = False
            self.state = s
        v1 = self.state.v.tolist()
        inv = 1.0 / self.dt
        self.accel_ned = ((v1[0] - v0[0]) * inv, (v1[1] - v0[1]) * inv, (v1[2] - v0[2]) * inv)

    def _ground(self, s: PlantState, p: list[float]) -> PlantState:
        v = s.v.tolist()
        thrust = self._kt * sum(o * o for o in s.rotor.tolist())
        q = s.q.tolist()
        # vertical component of thrust (body -z axis in NED: -R[:, 2])
        uz = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
        pressed = thrust * uz < self.weight_n
        self.on_ground = True
        if pressed:
            w, _, _, z = q
            yaw = math.atan2(2.0 * (w * z + q[1] * q[2]), 1.0 - 2.0 * (q[2] * q[2] + z * z))
            out = PlantState(p=np.array((p[0], p[1], 0.0)), v=np.zeros(3),
                             q=np.array((math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))),
                             w=np.zeros(3), rotor=s.rotor)
            self.resting = True
        else:
            out = PlantState(p=np.array((p[0], p[1], 0.0)),
                             v=np.array((v[0], v[1], min(v[2], 0.0))), q=s.q, w=s.w,
                             rotor=s.rotor)
            self.resting = False
        self.state = out
        return out

    @property
    def gust_ned_m_s(self) -> Vec3:
        return (self._gust[0], self._gust[1], self._gust[2])
