"""The flight's control cascade offline: IB-SMC -> PX4's inner loops -> the plant, no MAVLink.

The same pieces the mock flies with (``sitl_mock.control``: PX4's attitude P, rate PID
and allocation; ``ibsmc_offboard.model.rk4_step``: the paper's plant on airframe_x with
its motor lag), the same outer controller ``ibsmc-fly`` runs
(:class:`ibsmc_offboard.flightcontrol.IbsmcOffboardController`) at the control rate, fed
the vehicle state ``latency_s`` late (telemetry + estimator), no sensor noise. It answers
"are these gains stable behind PX4's attitude loop, and how well do they track?" in a
second or two per flight, deterministically; ``bench/flight_gains.py sweep`` then checks
the answer against the mock itself.

    python -m bench.offline_cascade [--gains FILE] [--rate HZ] [--latency S]
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from ibsmc_offboard.flightcontrol import Envelope, IbsmcOffboardController, tilt_of_quat
from ibsmc_offboard.frames import quat_to_matrix
from ibsmc_offboard.mission import load_mission, plan
from ibsmc_offboard.model import hover_state, rk4_step
from ibsmc_offboard.params import CONFIG_DIR, LoopGains, load_airframe, load_gains
from sitl_mock.airframe import load_airframe as mock_airframe
from sitl_mock.control import Allocator, AttitudeControl, RateControl

ROOT = Path(__file__).resolve().parent.parent
PHYSICS_HZ = 500
ATTITUDE_HZ = 250


def simulate(loop: LoopGains, *, rate_hz: float = 50.0, latency_s: float = 0.02,
             mission: Path = ROOT / "missions" / "stadium.yaml",
             divergence_m: float = 10.0) -> dict[str, Any]:
    """Fly ``mission``'s reference from a hover at its first point; error statistics."""
    af = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    m = load_mission(mission)
    wp0 = m.waypoints[0]
    lat0 = wp0.lat_deg if wp0.lat_deg is not None else 0.0
    lon0 = wp0.lon_deg if wp0.lon_deg is not None else 0.0
    pl = plan(m, lat0, lon0, 0.0, start_ned=(0.0, 0.0, 0.0), start_yaw_rad=0.0)
    traj = pl.trajectory
    env = Envelope(tilt_max_rad=math.radians(35.0), thrust_min_norm=0.12, thrust_max_norm=1.0)
    alloc = Allocator(mock_airframe(CONFIG_DIR / "airframe_x.yaml"))   # the mock's reading
    hover_norm = af.weight_n / alloc.max_thrust_n
    ctrl = IbsmcOffboardController(loop, af, env, hover_norm)
    att, rc = AttitudeControl(), RateControl()
    state = hover_state(af, p=(0.0, 0.0, 0.0), yaw=0.0, frame="ned")
    dt = 1.0 / PHYSICS_HZ
    n_ctrl = max(1, round(PHYSICS_HZ / rate_hz))
    n_att = max(1, round(PHYSICS_HZ / ATTITUDE_HZ))
    delay_steps = max(0, round(latency_s * PHYSICS_HZ))
    history: deque[Any] = deque(maxlen=delay_steps + 1)
    q_sp, thrust = (1.0, 0.0, 0.0, 0.0), hover_norm
    rate_sp = (0.0, 0.0, 0.0)
    errs: list[tuple[float, float, float]] = []
    track: list[tuple[float, float, float]] = []
    peak_tilt = 0.0
    sat = 0
    steps = int((traj.duration_s + 2.0) * PHYSICS_HZ)
    for k in range(steps):
        t = k * dt
        history.append(state)
        if k % n_ctrl == 0:
            seen = history[0]               # the state as telemetry shows it, late
            ref = traj.sample(t)
            q = seen.q.tolist()
            sp = ctrl.update(ref, seen.p.tolist(), seen.v.tolist(), quat_to_matrix(q),
                             tilt_of_quat(q), n_ctrl * dt, integrate=True, airborne=True)
            q_sp, thrust = sp.q_ned_frd, sp.thrust_norm
            sat += sp.saturated
            e = tuple(float(ref.p[i]) - float(state.p[i]) for i in range(3))
            errs.append(e)  # type: ignore[arg-type]
            if ref.phase == "track":
                track.append(e)  # type: ignore[arg-type]
            if math.sqrt(sum(c * c for c in e)) > divergence_m:
                return {"diverged_at_s": round(t, 2), "stable": False}
        q = state.q.tolist()
        peak_tilt = max(peak_tilt, tilt_of_quat(q))
        if k % n_att == 0:
            rate_sp = att.update((q[0], q[1], q[2], q[3]), q_sp)
        w = state.w.tolist()
        torque = rc.update((w[0], w[1], w[2]), rate_sp, dt, landed=False)
        u = alloc.allocate(torque, thrust)
        rc.sat_pos, rc.sat_neg = alloc.saturation_flags()
        state = rk4_step(state, alloc.rotor_speeds(u), dt, af, "ned")
        if not np.all(np.isfinite(state.p)):
            return {"diverged_at_s": round(t, 2), "stable": False}

    def stats(v: list[tuple[float, float, float]]) -> dict[str, float]:
        a = np.asarray(v)
        return {"rms_n": float(np.sqrt(np.mean(a[:, 0] ** 2))),
                "rms_e": float(np.sqrt(np.mean(a[:, 1] ** 2))),
                "rms_d": float(np.sqrt(np.mean(a[:, 2] ** 2))),
                "rms_3d": float(np.sqrt(np.mean(np.sum(a * a, axis=1)))),
                "max_3d": float(np.max(np.sqrt(np.sum(a * a, axis=1))))}

    return {"stable": True, "tracking": stats(track), "overall": stats(errs),
            "peak_tilt_deg": math.degrees(peak_tilt), "saturated_fraction": sat / len(errs)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.offline_cascade")
    p.add_argument("--gains", type=Path, default=CONFIG_DIR / "gains_flight.yaml")
    p.add_argument("--rate", type=float, default=50.0)
    p.add_argument("--latency", type=float, default=0.02)
    args = p.parse_args(argv)
    res = simulate(load_gains(args.gains).translational, rate_hz=args.rate,
                   latency_s=args.latency)
    print(res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
