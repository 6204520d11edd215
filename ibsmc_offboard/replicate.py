"""The paper's simulation (SPEC 6; paper section 4.1), offline, in the paper's z-up frame.

Both IB-SMC loops (eqs 31-53) with Tables 1-2, the piecewise-linear reference, the force
and torque disturbances, the full nonlinear plant of SPEC 2 integrated with RK4.

One control period (``dt = 1 / control_rate_hz``), in order:

1. sample the reference at ``t``; run the translational law (eq 52) on the current
   position and velocity -> alpha4;
2. allocate (eqs 27-29) with the current attitude -> roll_d, pitch_d (yaw_d = 0) and T;
3. differentiate the commanded angles (``control.differentiator``: backward differences,
   optional first-order filter) -> eta_d_dot, eta_d_ddot;
4. run the rotational law (eq 40) -> M = alpha2 + Mg;
5. actuators: by default ideal, T and M act on the body as commanded (T may be
   negative). With ``rotor_limits`` T and M go through eq 30 to rotor speeds, negative
   squares become 0 and speeds are clamped to ``[Omega_min, Omega_max]`` (the paper says
   the rotor speed was limited but gives no figure; the airframe's maximum is the
   project's assumption, thrust-to-weight 2). Not the default because with Table 2's
   gains the very first sample asks for 80 N (16 times the weight) to start the 2.5 m/s
   climb, and with the assumed limit the loops never recover: that run reports errors
   of metres, and says so;
6. advance the plant over ``physics_substeps`` RK4 steps, the disturbances redrawn at
   every physics step.

The attitude law is fed ``eta_dot = w`` (the paper: "omega_B can be assimilated to
eta_dot", SPEC 5); ``eta_dot="euler"`` feeds ``W^-1 w`` instead. The replication reports
what it gets; nothing here is tuned toward the paper's figures.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import frames
from .control.allocation import allocate_zup
from .control.differentiator import DiffState, differentiate
from .control.ibsmc import (
    RotationalState,
    TranslationalState,
    rotational_law,
    translational_law,
)
from .errors import UsageError
from .model import (
    NoDisturbance,
    PaperDisturbance,
    PlantState,
    gyroscopic_torque,
    rk4_step,
    rk4_step_wrench,
    thrust_and_torque,
    unmix_floats,
)
from .params import Airframe, Gains, load_airframe, load_gains
from .trajectory_paper import PaperReference

FloatArray = NDArray[np.float64]

FRAME = "zup"

# Paper section 4.1: position error (desired - actual) at t = 5 s, m.
PAPER_ERROR_AT_5S_M = {"x": -0.0009372, "y": -0.001187, "z": -0.001044}
# Paper section 4.1 (Figure 7b-d): "the variation range of these rotational torques was
# from 0.05 N m to 0.15 N m".
PAPER_TORQUE_RANGE_N_M = (0.05, 0.15)

ETA_DOT_SOURCES = ("body", "euler")
# The run is stopped, and reported as diverged, when the error exceeds this (m).
DIVERGED_ERROR_M = 1000.0


@dataclass(frozen=True)
class ReplicationConfig:
    """Options of the replication; defaults are the faithful set described in SPEC 6."""

    airframe: Airframe
    gains: Gains
    duration_s: float = 10.0
    control_rate_hz: float = 1000.0
    physics_substeps: int = 4           # physics at 4 kHz with 1 kHz control
    seed: int = 0
    rotor_limits: bool = False          # eq 30 + rotor speed clamp; off: ideal actuators
    disturbance: bool = True
    diff_tau_s: float = 0.0             # differentiator filter; 0 = plain backward differences
    eta_dot: str = "body"               # "body": w, as the paper does ("omega can be
                                        # assimilated to eta_dot", section 2.1; SPEC 5);
                                        # "euler": W^-1 w (eq 3)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise UsageError(f"duration must be > 0 s, got {self.duration_s}")
        if not (math.isfinite(self.control_rate_hz) and 1.0 <= self.control_rate_hz <= 1e5):
            raise UsageError(f"control rate must be in [1, 100000] Hz, got "
                             f"{self.control_rate_hz}")
        if not 1 <= self.physics_substeps <= 1000:
            raise UsageError(f"physics substeps must be in [1, 1000], got "
                             f"{self.physics_substeps}")
        if not (math.isfinite(self.diff_tau_s) and self.diff_tau_s >= 0):
            raise UsageError(f"differentiator time constant must be >= 0 s, got "
                             f"{self.diff_tau_s}")
        if self.eta_dot not in ETA_DOT_SOURCES:
            raise UsageError(f"eta-dot source must be 'euler' or 'body', got "
                             f"{self.eta_dot!r}")

    def options(self) -> dict[str, Any]:
        return {
            "frame": "paper z-up",
            "airframe": self.airframe.name,
            "gains": self.gains.name,
            "duration_s": self.duration_s,
            "control_rate_hz": self.control_rate_hz,
            "physics_rate_hz": self.control_rate_hz * self.physics_substeps,
            "integrator": "RK4, fixed step",
            "seed": self.seed,
            "rotor_limits": self.rotor_limits,
            "rotor_speed_range_rad_s": [self.airframe.rotor_speed_min_rad_s,
                                        self.airframe.rotor_speed_max_rad_s],
            "thrust_to_weight": round(self.airframe.thrust_to_weight, 4),
            "disturbance": self.disturbance,
            "differentiator": ("backward differences" if self.diff_tau_s == 0 else
                               f"backward differences, first-order filter tau = "
                               f"{self.diff_tau_s:g} s"),
            "eta_dot": ("W^-1 w (eq 3)" if self.eta_dot == "euler"
                        else "w (hover approximation)"),
            "sat_mode": {"translational": self.gains.translational.sat_mode,
                         "rotational": self.gains.rotational.sat_mode},
            "textbook_cross_term": {
                "translational": self.gains.translational.textbook_cross_term,
                "rotational": self.gains.rotational.textbook_cross_term},
            "anti_windup": False,
        }


@dataclass
class ReplicationResult:
    """Time series (one row per control sample) and the run's settings."""

    config: ReplicationConfig
    t: FloatArray            # (N,) s
    p_d: FloatArray          # (N, 3) reference position, m (z-up)
    p: FloatArray            # (N, 3) position, m
    v_d: FloatArray          # (N, 3) reference velocity, m/s
    v: FloatArray            # (N, 3) velocity, m/s
    eta_d: FloatArray        # (N, 3) commanded roll, pitch, yaw, rad
    eta: FloatArray          # (N, 3) roll, pitch, yaw, rad
    thrust_cmd: FloatArray   # (N,) T of eq 29, N
    torque_cmd: FloatArray   # (N, 3) M of eq 36, N m
    thrust_applied: FloatArray   # (N,) after the rotor limits, N
    torque_applied: FloatArray   # (N, 3) after the rotor limits, N m
    rotor: FloatArray        # (N, 4) rotor speeds, rad/s
    wall_time_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    diverged_at_s: float | None = None

    @property
    def error(self) -> FloatArray:
        """Position error desired - actual, m (the paper's sign)."""
        return self.p_d - self.p

    def summary(self) -> dict[str, Any]:
        return summarize(self)


def run(config: ReplicationConfig) -> ReplicationResult:
    """Run the replication; pure apart from the wall-clock measurement it reports."""
    wall0 = time.perf_counter()
    af = config.airframe
    gt = config.gains.translational
    gr = config.gains.rotational
    dt = 1.0 / config.control_rate_hz
    n_sub = config.physics_substeps
    h = dt / n_sub
    m, g = af.mass_kg, af.gravity_m_s2
    inertia = af.inertia_kg_m2
    ref = PaperReference()
    rng = np.random.default_rng(config.seed)
    dist: PaperDisturbance | NoDisturbance = (PaperDisturbance(rng, frame=FRAME)
                                              if config.disturbance else NoDisturbance())
    # Initial state, section 4.1: eta = 0, w = 0, v = 0 at P0; rotors at hover speed.
    state = PlantState(p=ref.start, v=np.zeros(3), q=np.array(frames.Q_IDENTITY),
                       w=np.zeros(3), rotor=np.full(4, af.hover_rotor_speed_rad_s))
    ts = TranslationalState.zero()
    rs = RotationalState.zero()
    ds = DiffState()
    n_steps = int(round(config.duration_s * config.control_rate_hz))
    rows: list[tuple[float, ...]] = []
    use_body_rates = config.eta_dot == "body"
    gyro = af.rotor_inertia_kg_m2 > 0
    diverged_at: float | None = None
    for k in range(n_steps + 1):
        t = k * dt
        s = ref.sample(t)
        q = state.q.tolist()
        w = state.w.tolist()
        roll, pitch, yaw = frames.quat_to_euler(q)
        eta_dot = (w if use_body_rates
                   else frames.euler_rates_from_body_rates(roll, pitch, w))
        tr = translational_law(gt, ts, s.p, s.v, s.a, state.p, state.v, dt)
        al = allocate_zup(tr.alpha4, s.yaw, frames.quat_to_matrix(q), m, g)
        eta_d = (al.roll_d, al.pitch_d, al.yaw_d)
        rate, acc, ds = differentiate(ds, eta_d, dt, config.diff_tau_s)
        mg = gyroscopic_torque(af, w, state.rotor, FRAME) if gyro else None
        ro = rotational_law(gr, rs, eta_d, rate, acc, (roll, pitch, yaw), eta_dot, w,
                            inertia, dt, gyro_torque=mg)
        T = al.thrust_n
        mx, my, mz = ro.torque.tolist()
        if config.rotor_limits:
            sq = unmix_floats(af, T, mx, my, mz, FRAME)
            omega = [math.sqrt(x) if x > 0.0 else 0.0 for x in sq]   # rk4_step clamps
            ta, ma = thrust_and_torque(af, [min(af.rotor_speed_max_rad_s,
                                                max(af.rotor_speed_min_rad_s, o))
                                            for o in omega], FRAME)
            t_app, m_app = ta, ma.tolist()
        else:
            t_app, m_app = T, [mx, my, mz]
        rows.append((t, *s.p.tolist(), *state.p.tolist(), *s.v.tolist(),
                     *state.v.tolist(), *eta_d, roll, pitch, yaw, T, mx, my, mz,
                     t_app, *m_app, *state.rotor.tolist()))
        if k == n_steps:
            break
        try:
            for j in range(n_sub):
                tj = t + j * h
                f = dist.force(tj)
                tq = dist.torque(tj)
                if config.rotor_limits:
                    state = rk4_step(state, omega, h, af, FRAME, f, tq)
                else:
                    state = rk4_step_wrench(state, T, (mx, my, mz), h, af, FRAME, f, tq)
        except FloatingPointError:
            diverged_at = t
            break
        if float(np.max(np.abs(state.p - s.p))) > DIVERGED_ERROR_M:
            diverged_at = t + dt
            break
        ts = tr.next_state()
        rs = ro.next_state()
    a = np.array(rows)
    notes = [
        "rotor limits " + ("on: T and M pass through eq 30, negative squares -> 0, speeds "
                           f"clamped to [{af.rotor_speed_min_rad_s:g}, "
                           f"{af.rotor_speed_max_rad_s:g}] rad/s (thrust-to-weight "
                           f"{af.thrust_to_weight:.2f}; the paper gives no figure)"
                           if config.rotor_limits else
                           "off: the commanded T and M act on the body unlimited"),
    ]
    if diverged_at is not None:
        notes.append(f"diverged at t = {diverged_at:.3f} s (plant non-finite or error > "
                     f"{DIVERGED_ERROR_M:g} m): the run was stopped there")
    return ReplicationResult(
        config=config, t=a[:, 0], p_d=a[:, 1:4], p=a[:, 4:7], v_d=a[:, 7:10],
        v=a[:, 10:13], eta_d=a[:, 13:16], eta=a[:, 16:19], thrust_cmd=a[:, 19],
        torque_cmd=a[:, 20:23], thrust_applied=a[:, 23], torque_applied=a[:, 24:27],
        rotor=a[:, 27:31], wall_time_s=time.perf_counter() - wall0, notes=notes,
        diverged_at_s=diverged_at)


def _axes(values: FloatArray, names: tuple[str, ...]) -> dict[str, float]:
    return {n: float(v) for n, v in zip(names, values, strict=True)}


def _torque_range(M: FloatArray) -> dict[str, dict[str, float]]:
    absM = np.abs(M)
    out = {}
    for i, n in enumerate(("roll", "pitch", "yaw")):
        col = absM[:, i]
        out[n] = {"min": float(col.min()), "max": float(col.max()),
                  "p05": float(np.percentile(col, 5)), "p95": float(np.percentile(col, 95))}
    out["overall"] = {"min": float(absM.min()), "max": float(absM.max()),
                      "p05": float(np.percentile(absM, 5)),
                      "p95": float(np.percentile(absM, 95))}
    return out


def summarize(res: ReplicationResult) -> dict[str, Any]:
    """The figures the paper reports, and a few more, as a JSON-ready dict."""
    xyz = ("x", "y", "z")
    err = res.error
    cfg = res.config
    k5 = int(round(5.0 * cfg.control_rate_hz))
    have_5s = k5 < len(res.t)
    k5 = min(k5, len(res.t) - 1)
    e3d = np.linalg.norm(err, axis=1)
    rms = _axes(np.sqrt(np.mean(err**2, axis=0)), xyz)
    rms["3d"] = float(np.sqrt(np.mean(e3d**2)))
    mx = _axes(np.max(np.abs(err), axis=0), xyz)
    mx["3d"] = float(e3d.max())
    late = res.t >= 2.0
    rms_late = _axes(np.sqrt(np.mean(err[late] ** 2, axis=0)), xyz) if late.any() else {}
    rpy = ("roll", "pitch", "yaw")
    windows = {}
    for name, lo, hi in (("0-5s", 0.0, 5.0), ("5-10s", 5.0, float("inf"))):
        sel = (res.t >= lo) & (res.t < hi)
        if sel.any():
            windows[name] = {
                "rms_error_m": _axes(np.sqrt(np.mean(err[sel] ** 2, axis=0)), xyz),
                "max_abs_error_m": _axes(np.max(np.abs(err[sel]), axis=0), xyz),
                "peak_attitude_deg": _axes(np.degrees(np.max(np.abs(res.eta[sel]), axis=0)),
                                           rpy)}
    return {
        "error_at_5s_m": (_axes(err[k5], xyz) if have_5s
                          else {n: None for n in xyz}),
        "paper_error_at_5s_m": dict(PAPER_ERROR_AT_5S_M),
        "time_of_error_sample_s": float(res.t[k5]),
        "rms_error_m": rms,
        "max_abs_error_m": mx,
        "rms_error_after_2s_m": rms_late,
        "peak_attitude_deg": _axes(np.degrees(np.max(np.abs(res.eta), axis=0)), rpy),
        "peak_attitude_cmd_deg": _axes(np.degrees(np.max(np.abs(res.eta_d), axis=0)), rpy),
        "torque_abs_range_n_m": {"commanded": _torque_range(res.torque_cmd),
                                 "applied": _torque_range(res.torque_applied)},
        "paper_torque_range_n_m": list(PAPER_TORQUE_RANGE_N_M),
        "thrust_range_n": {
            "commanded": {"min": float(res.thrust_cmd.min()),
                          "max": float(res.thrust_cmd.max())},
            "applied": {"min": float(res.thrust_applied.min()),
                        "max": float(res.thrust_applied.max())}},
        "final_error_m": _axes(err[-1], xyz),
        "windows": windows,
        "finite": bool(np.isfinite(res.p).all() and np.isfinite(res.eta).all()),
        "diverged_at_s": res.diverged_at_s,
        "simulated_s": float(res.t[-1]),
        "options": cfg.options(),
        "notes": list(res.notes),
        "wall_time_s": res.wall_time_s,
        "real_time_factor": (cfg.duration_s / res.wall_time_s if res.wall_time_s > 0
                             else float("inf")),
    }


def default_config(**overrides: Any) -> ReplicationConfig:
    """The paper's airframe and gains (configs/) with any option overridden."""
    airframe = overrides.pop("airframe", None) or load_airframe()
    gains = overrides.pop("gains", None) or load_gains()
    return ReplicationConfig(airframe=airframe, gains=gains, **overrides)


def write_outputs(res: ReplicationResult, out_dir: str, figures: bool = True
                  ) -> list[str]:
    """Write summary.json, timeseries.csv and (optionally) Figures 4-7 as PNG; the paths."""
    import json
    from pathlib import Path

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    summary_path = out / "summary.json"
    summary_path.write_text(json.dumps(res.summary(), indent=2) + "\n", encoding="utf-8")
    written.append(str(summary_path))
    header = ("time_s,x_d_m,y_d_m,z_d_m,x_m,y_m,z_m,roll_d_rad,pitch_d_rad,yaw_d_rad,"
              "roll_rad,pitch_rad,yaw_rad,thrust_cmd_n,m_roll_cmd_n_m,m_pitch_cmd_n_m,"
              "m_yaw_cmd_n_m,thrust_applied_n,m_roll_applied_n_m,m_pitch_applied_n_m,"
              "m_yaw_applied_n_m")
    table = np.column_stack([res.t, res.p_d, res.p, res.eta_d, res.eta, res.thrust_cmd,
                             res.torque_cmd, res.thrust_applied, res.torque_applied])
    csv_path = out / "timeseries.csv"
    np.savetxt(csv_path, table, delimiter=",", header=header, comments="", fmt="%.9g")
    written.append(str(csv_path))
    if figures:
        from . import plots

        written.append(plots.plot_track_3d(res.p_d, res.p, out / "fig4_track_3d.png",
                                           v=res.v))
        written.append(plots.plot_position_error(res.t, res.p_d, res.p,
                                                 out / "fig5_position_error.png"))
        written.append(plots.plot_attitude(res.t, res.eta_d, res.eta,
                                           out / "fig6_attitude.png"))
        written.append(plots.plot_thrust_torques(
            res.t, res.thrust_cmd, res.torque_cmd, out / "fig7_thrust_torques.png",
            thrust_applied=res.thrust_applied, torques_applied=res.torque_applied))
    return written


__all__ = [
    "PAPER_ERROR_AT_5S_M",
    "PAPER_TORQUE_RANGE_N_M",
    "ReplicationConfig",
    "ReplicationResult",
    "default_config",
    "run",
    "summarize",
    "write_outputs",
]

