"""The position controllers side by side on the same states: ``python -m bench --only core``.

Times one call (microseconds, median of batches) of:

* the IB-SMC translational law (eqs 43-53, :func:`translational_law`);
* the allocation to attitude and thrust (docs/math.md §3, :func:`allocate_ned`);
* the flight's whole controller step (law + allocation + conditional anti-windup + hover
  thrust estimate, :meth:`IbsmcOffboardController.update`: what ``ibsmc-fly`` runs);
* PX4's P-PID position cascade as reimplemented in the project
  (:class:`PX4PositionControl`, position -> velocity PID -> thrust vector -> attitude);
* rotorpy's SE3 controller (``rotorpy.controllers.quadrotor_control.SE3Control``, Lee et
  al.; position PD, attitude, moments and motor speeds), if rotorpy is installed
  (the ``bench`` extra).

The states: 64 points of the stadium mission's reference (position, velocity,
acceleration, yaw), the vehicle off by a seeded random error (sigma 0.1 m, 0.1 m/s, 3
deg). rotorpy gets the same states in its z-up frame (x north, y west, z up). Every
controller is cycled through all 64 in the same order, the controllers' batches
interleaved so that the ratios hold on a busy machine.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ibsmc_offboard import frames
from ibsmc_offboard.control.allocation import allocate_ned
from ibsmc_offboard.control.ibsmc import TranslationalState, translational_law
from ibsmc_offboard.control.ppid import PX4PositionControl
from ibsmc_offboard.flightcontrol import Envelope, IbsmcOffboardController, tilt_of_quat
from ibsmc_offboard.mission import load_mission, plan
from ibsmc_offboard.params import CONFIG_DIR, load_airframe, load_gains
from ibsmc_offboard.simflight import STADIUM, STADIUM_HOME

from .bench_core import time_interleaved_us
from .table import Row, missing, row

N_STATES = 64
SECTION = "core"


class _State:
    """One benchmark state: a reference sample and the vehicle near it (NED)."""

    def __init__(self, ref: Any, p: tuple[float, float, float], v: tuple[float, float, float],
                 q: tuple[float, float, float, float], w: tuple[float, float, float]) -> None:
        self.ref = ref
        self.p, self.v, self.q, self.w = p, v, q, w
        self.R = frames.quat_to_matrix(q)
        self.tilt = tilt_of_quat(q)
        self.p_np, self.v_np = np.array(p), np.array(v)
        self.pd = np.asarray(ref.p, dtype=float)
        self.vd = np.asarray(ref.v, dtype=float)
        self.ad = np.asarray(ref.a, dtype=float)
        self.ref_t = tuple(tuple(float(x) for x in vec) for vec in (ref.p, ref.v, ref.a))


def make_states(n: int = N_STATES, seed: int = 0) -> list[_State]:
    mission = load_mission(STADIUM)
    traj = plan(mission, *STADIUM_HOME).trajectory
    rng = np.random.default_rng(seed)
    out = []
    for t in np.linspace(1.0, float(traj.duration_s) - 1.0, n):
        ref = traj.sample(float(t))
        dp, dv = rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3)
        att = rng.normal(0, math.radians(3.0), 3)
        q = frames.euler_to_quat(float(att[0]), float(att[1]), float(ref.yaw + att[2]))
        p = tuple(float(x) for x in np.asarray(ref.p) + dp)
        v = tuple(float(x) for x in np.asarray(ref.v) + dv)
        w = tuple(float(x) for x in rng.normal(0, 0.1, 3))
        out.append(_State(ref, p, v, q, w))  # type: ignore[arg-type]
    return out


def _cycle(states: list[_State], step: Callable[[_State], object]) -> Callable[[], object]:
    """A no-argument callable that runs ``step`` on the next state each call."""
    k = [0]
    n = len(states)

    def call() -> object:
        s = states[k[0]]
        k[0] = (k[0] + 1) % n
        return step(s)
    return call


def _rotorpy_step(states: list[_State]) -> Callable[[_State], object]:
    from rotorpy.controllers.quadrotor_control import SE3Control
    from rotorpy.vehicles.crazyflie_params import quad_params

    se3 = SE3Control(quad_params)
    flip = np.array([1.0, -1.0, -1.0])      # NED -> z-up (x north, y west, z up)
    prepared = {}
    for s in states:
        w, x, y, z = s.q                     # conjugation by the 180 deg turn about x
        prepared[id(s)] = (
            {"x": s.p_np * flip, "v": s.v_np * flip, "q": np.array([x, -y, -z, w]),
             "w": np.array(s.w) * flip},
            {"x": s.pd * flip, "x_dot": s.vd * flip, "x_ddot": s.ad * flip,
             "x_dddot": np.zeros(3), "x_ddddot": np.zeros(3), "yaw": -float(s.ref.yaw),
             "yaw_dot": 0.0})

    def step(s: _State) -> object:
        state, flat = prepared[id(s)]
        return se3.update(0.0, state, flat)
    return step


def run(quick: bool = False) -> list[Row]:
    gains = load_gains(CONFIG_DIR / "gains_flight.yaml").translational
    af = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    env = Envelope(tilt_max_rad=math.radians(25.0))
    states = make_states()
    chi = TranslationalState(np.array([0.01, -0.02, 0.03]))
    dt = 0.02
    ctl = IbsmcOffboardController(gains, af, env, af.hover_thrust_norm)
    ppid = PX4PositionControl()
    alpha = {id(s): translational_law(gains, chi, s.pd, s.vd, s.ad, s.p, s.v, dt).alpha4
             for s in states}
    n = 4000 if quick else 20000

    def law(s: _State) -> object:
        return translational_law(gains, chi, s.pd, s.vd, s.ad, s.p, s.v, dt)

    def alloc(s: _State) -> object:
        return allocate_ned(alpha[id(s)], float(s.ref.yaw), s.R, af.mass_kg, af.gravity_m_s2,
                            af.hover_thrust_norm, env.tilt_max_rad, env.thrust_min_norm,
                            env.thrust_max_norm)

    def full(s: _State) -> object:
        return ctl.update(s.ref, s.p, s.v, s.R, s.tilt, dt, integrate=True, airborne=True)

    def px4(s: _State) -> object:
        pd, vd, ad = s.ref_t
        return ppid.update(dt, s.p, s.v, pd, vd, ad, float(s.ref.yaw))

    cases: list[tuple[str, Callable[[_State], object] | str]] = [
        ("IB-SMC translational update (eqs 43-53)", law),
        ("allocation to attitude + thrust (docs/math.md §3)", alloc),
        ("IB-SMC law + allocation + anti-windup (flight step)", full),
        ("PX4 P-PID position cascade (ppid.py)", px4),
    ]
    try:
        cases.append(("rotorpy SE3Control.update", _rotorpy_step(states)))
    except ImportError as exc:
        cases.append(("rotorpy SE3Control.update",
                      f"rotorpy not importable ({exc.name or exc}): pip install '.[bench]'"))
    rows: list[Row] = []
    timed = [(name, step) for name, step in cases if not isinstance(step, str)]
    for name, step in cases:
        if isinstance(step, str):
            rows.append(missing(SECTION, name, "us/call", step))
    got = time_interleaved_us([_cycle(states, step) for _, step in timed],  # type: ignore[arg-type]
                              n=n, batch=N_STATES // 4)
    samples: dict[str, np.ndarray] = {name: a for (name, _), a in zip(timed, got, strict=True)}
    base = float(np.median(samples[cases[0][0]]))
    step_base = float(np.median(samples[cases[2][0]]))
    for name, step in cases:
        if isinstance(step, str):
            continue
        med = float(np.median(samples[name]))
        if name == cases[0][0]:
            rows.insert(0, row(SECTION, name, samples[name], "us/call",
                               goal="< 20", check=lambda m: m < 20.0))
            continue
        detail = f"{med / base:.1f}x the law"
        if name not in (cases[1][0], cases[2][0]):
            detail += f", {med / step_base:.1f}x the flight step"
        rows.append(row(SECTION, name, samples[name], "us/call", detail=detail))
    order = [c[0] for c in cases]
    rows.sort(key=lambda r: order.index(r.name))
    return rows
