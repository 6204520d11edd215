"""The simulated world: the paper's plant stepped in NED with ground, wind and disturbances.

The plant is the mock's own (:class:`sitl_mock.plant.Plant`: the paper's rigid body in
NED on plain floats, no arrays per step); ``World.state`` is a :class:`TrueState` of
arrays, built when read (tests, the status), ``World.x`` / ``rotor_speeds`` the floats the
hot paths read. World frame: NED about the home point given on the command line,
ground level at ``z = 0`` (flat). The ground is a constraint applied after every step:

* the vehicle never goes below it (``z`` clamped to 0, downward velocity removed);
* while it is pressed onto the ground (thrust below weight) it rests: no horizontal
  motion, no rotation, level attitude with its heading kept (like SIH's "fake ground",
  PX4 simulator_sih/sih.cpp, plus the levelling a real landing gear does);
* resting and with the rotors stopped, the plant is not integrated at all (nothing can
  change), which keeps an idle mock cheap.

Wind: a steady wind (NED, m/s) plus gusts (a first-order Gauss-Markov process per axis,
``sigma`` m/s, time constant ``gust_tau_s``), applied as the force ``k (v_wind + gust)``
with ``k`` the airframe's translational drag (k1..k3) or, when those are zero (the paper's
simplified model), ``wind_drag_n_s_m``. The plant's own ``-k v`` drag acts as configured.
The paper's disturbances d1 (force, world) and d2 (torque, body) of docs/math.md §6 can be added,
their clock starting when the vehicle first enters OFFBOARD (the experiment's t = 0).

Faults (:mod:`sitl_mock.faults`): a weakened motor (thrust efficiency ``eff`` of one rotor:
its speed command is scaled by ``sqrt(eff)``, so its thrust and drag torque, both
proportional to the speed squared, scale by ``eff``, at full throttle too); discrete
1-cosine gusts added to the wind; the steady wind and the gust level changed at run time.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from .airframe import Airframe
from .plant import Flat, PaperDisturbance, Plant, Rotor

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class TrueState:
    """The plant's state as arrays (read by tests and the status, never per step)."""

    p: NDArray[np.float64]       # (3,) position, NED, m
    v: NDArray[np.float64]       # (3,) velocity, NED, m/s
    q: NDArray[np.float64]       # (4,) attitude (w, x, y, z), FRD -> NED
    w: NDArray[np.float64]       # (3,) body rate, FRD, rad/s
    rotor: NDArray[np.float64]   # (4,) actual rotor speeds, rad/s


class Noise:
    """Standard normal samples drawn in blocks from a numpy Generator (fast scalar access),
    with a digest of the values consumed (:meth:`digest`)."""

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        self._rng = rng
        self._block = block
        self._buf: list[float] = []
        self._drawn: np.ndarray | None = None     # the current block as drawn
        self._hash = hashlib.blake2b(digest_size=16)   # the blocks consumed in full
        self.consumed = 0

    def normal(self) -> float:
        if not self._buf:
            if self._drawn is not None:
                self._hash.update(self._drawn.tobytes())
            self._drawn = self._rng.standard_normal(self._block)
            self._buf = self._drawn.tolist()
        self.consumed += 1
        return self._buf.pop()

    def digest(self) -> str:
        """A digest of every value consumed so far (in the order drawn), and their count:
        two runs that met the same stretch of this stream give the same digest."""
        h = self._hash.copy()
        if self._drawn is not None:
            used = self._block - len(self._buf)      # consumed from the block's end
            h.update(self._drawn[self._block - used:].tobytes())
        h.update(str(self.consumed).encode())
        return h.hexdigest()


#: the mock's random streams, each seeded on its own from the run's seed (a child of
#: ``SeedSequence(seed)``, by its index here, so a stream added later shifts none) and
#: drawn on a schedule of vehicle time only (a physics step, an estimator update, a GPS
#: fix): one more message or a slower host shifts no stream, and turning one off (GPS
#: noise) leaves the others as they were
STREAMS = ("gps", "imu", "attitude", "estimator", "gust", "paper", "link")


class NoiseStreams:
    """One :class:`Noise` per stream of :data:`STREAMS` (``paper`` and ``link``: the
    numpy Generators their users draw from), seeded from ``seed``."""

    def __init__(self, seed: int) -> None:
        children = np.random.SeedSequence(seed).spawn(len(STREAMS))
        self.rngs = {name: np.random.default_rng(c) for name, c in zip(STREAMS, children,
                                                                          strict=True)}
        self._link_seq = children[STREAMS.index("link")]
        self.gps, self.imu, self.attitude, self.estimator, self.gust = (
            Noise(self.rngs[n]) for n in ("gps", "imu", "attitude", "estimator", "gust"))

    def link_rng(self, name: str) -> np.random.Generator:
        """The link model's generator of the link ``name``: one per link, so that a
        ground station's traffic on the wall clock cannot shift the lockstep link's
        losses and delays (the ``link`` stream's seed and the name's bytes)."""
        key = int.from_bytes(hashlib.blake2b(name.encode(), digest_size=4).digest(), "big")
        return np.random.default_rng(np.random.SeedSequence(
            self._link_seq.entropy, spawn_key=(*self._link_seq.spawn_key, key)))

    def digests(self) -> dict[str, str]:
        """Each noise stream's :meth:`Noise.digest`, and ``all``: of them together."""
        out = {n: getattr(self, n).digest()
               for n in ("gps", "imu", "attitude", "estimator", "gust")}
        out["all"] = hashlib.blake2b("".join(out.values()).encode(),
                                     digest_size=8).hexdigest()
        return out


@dataclass(frozen=True)
class WindConfig:
    wind_ned_m_s: Vec3 = (0.0, 0.0, 0.0)
    gust_sigma_m_s: float = 0.0
    gust_tau_s: float = 2.0
    wind_drag_n_s_m: float = 0.25     # used when the airframe has no translational drag


class World:
    """Plant state, ground contact and the disturbances; stepped at a fixed ``dt``."""

    def __init__(self, airframe: Airframe, dt: float, streams: NoiseStreams,
                 wind: WindConfig | None = None, paper_disturbances: bool = False,
                 yaw0: float = 0.0) -> None:
        self.airframe = airframe
        self.dt = dt
        self.streams = streams
        self.noise = streams.gust
        self.wind = wind or WindConfig()
        k = airframe.translational_drag_n_s_m
        self._k_wind = k if any(k) else (self.wind.wind_drag_n_s_m,) * 3
        self._gust = [0.0, 0.0, 0.0]
        self._has_wind = any(self.wind.wind_ned_m_s) or self.wind.gust_sigma_m_s > 0.0
        self.paper = PaperDisturbance(streams.rngs["paper"]) if paper_disturbances else None
        self.paper_t0: float | None = None       # set when the experiment clock starts
        cy, sy = math.cos(yaw0 / 2.0), math.sin(yaw0 / 2.0)
        self._plant = Plant(airframe)
        # the plant state as plain floats (what each step works on) and, built when asked
        # for, as a TrueState (see ``state``)
        self._x: Flat = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, cy, 0.0, 0.0, sy, 0.0, 0.0, 0.0)
        self._rotor: Rotor = (0.0, 0.0, 0.0, 0.0)
        self._state: TrueState | None = None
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
            d1 = self.paper.force(tp)
            d2 = self.paper.torque(tp)
            fx, fy, fz = fx + d1[0], fy + d1[1], fz + d1[2]
            tx, ty, tz = d2[0], d2[1], d2[2]
        return (fx, fy, fz), (tx, ty, tz)

    # ------------------------------------------------------------------------ state

    @property
    def state(self) -> TrueState:
        """The plant state (arrays; built from the floats the steps work on when first
        asked for after a step, then the same object until the next step)."""
        st = self._state
        if st is None:
            x = self._x
            st = self._state = TrueState(np.array(x[0:3]), np.array(x[3:6]),
                                         np.array(x[6:10]), np.array(x[10:13]),
                                         np.array(self._rotor, dtype=float))
        return st

    @property
    def x(self) -> Flat:
        """The plant state as 13 floats: position, velocity (NED), quaternion, body rate."""
        return self._x

    @property
    def position_ned(self) -> Vec3:
        """The true position (m, NED), without building a TrueState."""
        x = self._x
        return (x[0], x[1], x[2])

    @property
    def rotor_speeds(self) -> Rotor:
        """The actual rotor speeds (rad/s), without building a TrueState."""
        return self._rotor

    # ---------------------------------------------------------------------- stepping

    def step(self, omega_cmd: Sequence[float], t: float) -> None:
        """Advance by ``dt`` with rotor speed commands ``omega_cmd`` (rad/s) held.

        On plain floats (:meth:`sitl_mock.plant.Plant.step`): the same floats as the
        client's plant stepped on the same inputs (bench/physics_reference.py keeps the
        form this replaced; tests/unit/test_mock_core.py compares them step by step)."""
        self.steps += 1
        r = self._rotor
        if self.resting and max(omega_cmd) <= 0.0 \
                and (self.paper is None or self.paper_t0 is None):
            if (r[0] or r[1] or r[2] or r[3]) and max(r) < 1.0:
                # the motor lag decays forever: a rotor below 1 rad/s has stopped
                r = self._rotor = (0.0, 0.0, 0.0, 0.0)
                self._state = None
            if not (r[0] or r[1] or r[2] or r[3]):
                self.skipped_steps += 1
                if self.wind.gust_sigma_m_s > 0.0:
                    self._gust_step()    # drawn on vehicle time alone
                self.accel_ned = (0.0, 0.0, 0.0)
                return
        force, torque = self._external(t)
        if self.on_ground:
            # the ground carries the horizontal wind force while the vehicle rests
            thrust = self._kt * sum((r[0] * r[0], r[1] * r[1], r[2] * r[2], r[3] * r[3]))
            if thrust < self.weight_n:
                force = (0.0, 0.0, force[2])
        x0 = self._x
        ms = self._motor_scale
        if ms is not None:
            omega_cmd = [omega_cmd[0] * ms[0], omega_cmd[1] * ms[1], omega_cmd[2] * ms[2],
                         omega_cmd[3] * ms[3]]
        self._state = None
        try:
            x, r = self._plant.step(x0, r, omega_cmd, self.dt, force, torque)
        except (FloatingPointError, ValueError, OverflowError):
            # never crash: put the vehicle back on the ground at rest and count it
            self.resets += 1
            self._x = (x0[0], x0[1], 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            self._rotor = (0.0, 0.0, 0.0, 0.0)
            self.on_ground = self.resting = True
            return
        if x[2] >= 0.0:
            x = self._ground(x, r)
        else:
            self.on_ground = self.resting = False
        self._x, self._rotor = x, r
        inv = 1.0 / self.dt
        self.accel_ned = ((x[3] - x0[3]) * inv, (x[4] - x0[4]) * inv, (x[5] - x0[5]) * inv)

    def _ground(self, x: Flat, rotor: Rotor) -> Flat:
        """The state ``x`` (at or below the ground) put onto it; sets the contact flags."""
        thrust = self._kt * sum((rotor[0] * rotor[0], rotor[1] * rotor[1],
                                 rotor[2] * rotor[2], rotor[3] * rotor[3]))
        w, qx, qy, z = x[6], x[7], x[8], x[9]
        # vertical component of thrust (body -z axis in NED: -R[:, 2])
        uz = 1.0 - 2.0 * (qx * qx + qy * qy)
        pressed = thrust * uz < self.weight_n
        self.on_ground = True
        if pressed:
            yaw = math.atan2(2.0 * (w * z + qx * qy), 1.0 - 2.0 * (qy * qy + z * z))
            self.resting = True
            return (x[0], x[1], 0.0, 0.0, 0.0, 0.0, math.cos(yaw / 2), 0.0, 0.0,
                    math.sin(yaw / 2), 0.0, 0.0, 0.0)
        self.resting = False
        return (x[0], x[1], 0.0, x[3], x[4], min(x[5], 0.0), w, qx, qy, z, x[10], x[11], x[12])

    @property
    def gust_ned_m_s(self) -> Vec3:
        return (self._gust[0], self._gust[1], self._gust[2])
