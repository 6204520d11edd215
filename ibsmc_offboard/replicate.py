"""The paper's simulation (docs/math.md §6; paper section 4.1), offline, in the paper's z-up frame.

Both IB-SMC loops (eqs 31-53) with Tables 1-2, the piecewise-linear reference, the force
and torque disturbances, the full nonlinear plant of docs/math.md §2 integrated with RK4.

One control period (``dt = 1 / control_rate_hz``), in order:

1. sample the reference at ``t``; run the translational law (eq 52) on the current
   position and velocity -> alpha4;
2. allocate (eqs 27-29) with the current attitude -> roll_d, pitch_d (yaw_d = 0) and T;
3. differentiate the commanded angles (``control.differentiator``: backward differences,
   optional first-order filter) -> eta_d_dot, eta_d_ddot; or, with
   ``attitude_reference="command-filter"``, take eta_d_dot and eta_d_ddot from the
   second-order command filter of the same module (eta_d itself is tracked as commanded),
   or with ``"command-filter-output"`` let the filter's output and its two derivatives
   replace eta_d and its derivatives;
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
   every physics step. ``d2="torque"`` applies d2 as a body torque in N m (as printed);
   ``d2="acceleration"`` reads the same numbers as an angular acceleration in rad/s^2
   (the body feels ``I d2``).

``READINGS`` names the few modelling choices the paper leaves open, each stated in one
line, and ``config_for_reading`` builds the run of one; docs/replication.md explains them.

The attitude law is fed ``eta_dot = w`` (the paper: "omega_B can be assimilated to
eta_dot", docs/math.md §5); ``eta_dot="euler"`` feeds ``W^-1 w`` instead. The replication reports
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
from .control.differentiator import (
    CommandFilterState,
    DiffState,
    command_filter,
    differentiate,
)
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
from .trajectory.paper import PaperReference

FloatArray = NDArray[np.float64]

FRAME = "zup"

# Paper section 4.1: position error (desired - actual) at t = 5 s, m.
PAPER_ERROR_AT_5S_M = {"x": -0.0009372, "y": -0.001187, "z": -0.001044}
# Paper section 4.1 (Figure 7b-d): "the variation range of these rotational torques was
# from 0.05 N m to 0.15 N m".
PAPER_TORQUE_RANGE_N_M = (0.05, 0.15)
# Paper section 4.1 (Figure 7a): "the value of the thrust T was 3.142 x 10 4" as
# extracted; the sign of the exponent may have been lost with the other minus signs.
PAPER_THRUST_AS_PRINTED = "3.142 x 10^4 as printed (the exponent's sign may be lost)"

ETA_DOT_SOURCES = ("body", "euler")
D2_READINGS = ("torque", "acceleration")
ATTITUDE_REFERENCES = ("differences", "command-filter", "command-filter-output")
# Natural frequency of the attitude command filter (rad/s), zeta = 1. Fixed before any
# run, from Table 2: at least the attitude loop's own rate inside the boundary layer
# (Q1 + eps1 / Delta = 7 1/s) and no slower than the position loop that produces the
# command (its fastest rate, Q2 = 50 1/s): the smallest value meeting both is Q2.
COMMAND_FILTER_WN_RAD_S = 50.0
# The run is stopped, and reported as diverged, when the error exceeds this (m).
DIVERGED_ERROR_M = 1000.0


@dataclass(frozen=True)
class ReplicationConfig:
    """Options of the replication; defaults are the faithful set described in docs/math.md §6."""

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
                                        # assimilated to eta_dot", section 2.1; docs/math.md §5);
                                        # "euler": W^-1 w (eq 3)
    d2: str = "torque"                  # "torque": d2 in N m, body frame (as printed);
                                        # "acceleration": d2 in rad/s^2 (the body gets I d2)
    attitude_reference: str = "differences"   # or "command-filter" (the derivatives),
                                              # "command-filter-output" (all three)
    command_filter_wn_rad_s: float = COMMAND_FILTER_WN_RAD_S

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
        if self.d2 not in D2_READINGS:
            raise UsageError(f"d2 must be 'torque' or 'acceleration', got {self.d2!r}")
        if self.attitude_reference not in ATTITUDE_REFERENCES:
            raise UsageError(f"attitude reference must be one of "
                             f"{', '.join(ATTITUDE_REFERENCES)}, got "
                             f"{self.attitude_reference!r}")
        if not (math.isfinite(self.command_filter_wn_rad_s)
                and self.command_filter_wn_rad_s > 0):
            raise UsageError(f"command filter frequency must be > 0 rad/s, got "
                             f"{self.command_filter_wn_rad_s}")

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
            "reading": reading_of(self),
            "differentiator": (f"second-order command filter, wn = "
                               f"{self.command_filter_wn_rad_s:g} rad/s, zeta = 1"
                               + (": the derivatives" if self.attitude_reference
                                  == "command-filter" else ": output and derivatives")
                               if self.attitude_reference != "differences" else
                               "backward differences" if self.diff_tau_s == 0 else
                               f"backward differences, first-order filter tau = "
                               f"{self.diff_tau_s:g} s"),
            "d2": ("body torque, N m (as printed)" if self.d2 == "torque"
                   else "angular acceleration, rad/s^2 (the body gets I d2)"),
            "eta_dot": ("W^-1 w (eq 3)" if self.eta_dot == "euler"
                        else "w (hover approximation)"),
            "sat_mode": {"translational": self.gains.translational.sat_mode,
                         "rotational": self.gains.rotational.sat_mode},
            "textbook_cross_term": {
                "translational": self.gains.translational.textbook_cross_term,
                "rotational": self.gains.rotational.textbook_cross_term},
            "anti_windup": False,
        }


@dataclass(frozen=True)
class Reading:
    """One way of reading what the paper leaves open: a name, one line, the options."""

    name: str
    statement: str
    options: dict[str, Any]


# The readings, each a modelling choice fixed before looking at its result (none is
# tuned toward the paper's figures). docs/replication.md gives the reasons for each.
READINGS: dict[str, Reading] = {r.name: r for r in (
    Reading("literal",
            "as printed: d2 a body torque in N m, eta_d's derivatives by backward "
            "differences at the control rate, ideal actuators",
            {}),
    Reading("d2-acceleration",
            "d2's numbers as an angular acceleration in rad/s^2 (the body feels I d2), "
            "the reading under which eq 42's eps1 >= |I^-1 d2| holds; literal otherwise",
            {"d2": "acceleration"}),
    Reading("command-filter",
            "eta_d's first and second derivatives from a critically damped second-order "
            f"command filter (wn = {COMMAND_FILTER_WN_RAD_S:g} rad/s = Q2) on the "
            "allocation's angles instead of backward differences; literal otherwise",
            {"attitude_reference": "command-filter"}),
    Reading("combined",
            "d2-acceleration and command-filter together",
            {"d2": "acceleration", "attitude_reference": "command-filter"}),
    Reading("command-filter-output",
            "command-filter, and the filter's output also replaces eta_d in the attitude "
            "error (command-filtered backstepping's form); literal otherwise",
            {"attitude_reference": "command-filter-output"}),
    Reading("rotor-limited",
            "literal, with T and M through eq 30 and the rotor speeds clamped to the "
            "airframe's range (thrust-to-weight 2, not in the paper): the limit the paper "
            "mentions for Figure 7a",
            {"rotor_limits": True}),
)}
READING_NAMES = tuple(READINGS)
# The options a reading sets, and their values in the literal reading.
_READING_FIELDS = {"d2": "torque", "attitude_reference": "differences",
                   "rotor_limits": False}


def reading_of(config: ReplicationConfig) -> str:
    """The name of the reading ``config`` runs, or "custom" when other options differ."""
    if (config.diff_tau_s != 0.0 or config.eta_dot != "body"
            or config.command_filter_wn_rad_s != COMMAND_FILTER_WN_RAD_S):
        return "custom"
    chosen = {f: getattr(config, f) for f in _READING_FIELDS}
    for r in READINGS.values():
        if chosen == {**_READING_FIELDS, **r.options}:
            return r.name
    return "custom"


@dataclass
class ReplicationResult:
    """Time series (one row per control sample) and the run's settings."""

    config: ReplicationConfig
    t: FloatArray            # (N,) s
    p_d: FloatArray          # (N, 3) reference position, m (z-up)
    p: FloatArray            # (N, 3) position, m
    v_d: FloatArray          # (N, 3) reference velocity, m/s
    v: FloatArray            # (N, 3) velocity, m/s
    eta_d: FloatArray        # (N, 3) commanded roll, pitch, yaw (the allocation's), rad
    eta: FloatArray          # (N, 3) roll, pitch, yaw, rad
    thrust_cmd: FloatArray   # (N,) T of eq 29, N
    torque_cmd: FloatArray   # (N, 3) M of eq 36, N m
    thrust_applied: FloatArray   # (N,) after the rotor limits, N
    torque_applied: FloatArray   # (N, 3) after the rotor limits, N m
    rotor: FloatArray        # (N, 4) rotor speeds, rad/s
    eta_ref: FloatArray      # (N, 3) the attitude the law tracked: eta_d, or with
                             # "command-filter-output" the filter's output, rad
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
    cf = CommandFilterState()
    use_filter = config.attitude_reference != "differences"
    track_filter = config.attitude_reference == "command-filter-output"
    wn = config.command_filter_wn_rad_s
    d2_gain = np.array(inertia) if config.d2 == "acceleration" else None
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
        if use_filter:
            y, rate, acc, cf = command_filter(cf, eta_d, dt, wn)
            eta_r = y if track_filter else eta_d
        else:
            eta_r = eta_d
            rate, acc, ds = differentiate(ds, eta_d, dt, config.diff_tau_s)
        mg = gyroscopic_torque(af, w, state.rotor, FRAME) if gyro else None
        ro = rotational_law(gr, rs, eta_r, rate, acc, (roll, pitch, yaw), eta_dot, w,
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
                     t_app, *m_app, *state.rotor.tolist(), *eta_r))
        if k == n_steps:
            break
        try:
            for j in range(n_sub):
                tj = t + j * h
                f = dist.force(tj)
                tq = dist.torque(tj)
                if d2_gain is not None:
                    tq = tq * d2_gain       # rad/s^2 -> the torque that gives it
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
        rotor=a[:, 27:31], eta_ref=a[:, 31:34], wall_time_s=time.perf_counter() - wall0,
        notes=notes, diverged_at_s=diverged_at)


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


def _signed_peak(x: FloatArray) -> float:
    """The sample of largest magnitude, with its sign."""
    return float(x[int(np.argmax(np.abs(x)))])


def _percentiles(M: FloatArray) -> dict[str, dict[str, float]]:
    """Signed 5th and 95th percentiles of each torque component over the run."""
    return {n: {"p05": float(np.percentile(M[:, i], 5)),
                "p95": float(np.percentile(M[:, i], 95))}
            for i, n in enumerate(("roll", "pitch", "yaw"))}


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
                                           rpy),
                "torque_cmd_percentiles_n_m": _percentiles(res.torque_cmd[sel]),
                "torque_cmd_median_abs_n_m": _axes(np.median(np.abs(res.torque_cmd[sel]),
                                                             axis=0), rpy)}
    # tilt: the angle between body z and world z, cos = cos(roll) cos(pitch) (R33)
    cos_tilt = np.clip(np.cos(res.eta[:, 0]) * np.cos(res.eta[:, 1]), -1.0, 1.0)
    peak_tilt = float(np.degrees(np.arccos(cos_tilt).max()))
    return {
        "reading": cfg.options()["reading"],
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
        "peak_tilt_deg": peak_tilt,
        "tumbled": peak_tilt > 90.0,
        "torque_percentiles_n_m": {"commanded": _percentiles(res.torque_cmd),
                                   "applied": _percentiles(res.torque_applied)},
        "thrust_peak_n": {"commanded": _signed_peak(res.thrust_cmd),
                          "applied": _signed_peak(res.thrust_applied)},
        "paper_thrust_peak_as_printed": PAPER_THRUST_AS_PRINTED,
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


def config_for_reading(name: str, **overrides: Any) -> ReplicationConfig:
    """The run of reading ``name``; ``overrides`` (seed, duration, ...) apply on top."""
    if name not in READINGS:
        raise UsageError(f"unknown reading {name!r}; the readings are "
                         f"{', '.join(READING_NAMES)}")
    return default_config(**{**READINGS[name].options, **overrides})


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
              "m_yaw_applied_n_m,roll_ref_rad,pitch_ref_rad,yaw_ref_rad")
    table = np.column_stack([res.t, res.p_d, res.p, res.eta_d, res.eta, res.thrust_cmd,
                             res.torque_cmd, res.thrust_applied, res.torque_applied,
                             res.eta_ref])
    csv_path = out / "timeseries.csv"
    np.savetxt(csv_path, table, delimiter=",", header=header, comments="", fmt="%.9g")
    written.append(str(csv_path))
    if figures:
        from .report import figures as plots

        tag = f", reading {reading_of(res.config)}"
        written.append(plots.plot_track_3d(res.p_d, res.p, out / "fig4_track_3d.png",
                                           v=res.v,
                                           title="3-D trajectory tracking (Figure 4)" + tag))
        written.append(plots.plot_position_error(
            res.t, res.p_d, res.p, out / "fig5_position_error.png",
            title="Position and position error (Figure 5)" + tag))
        tracked = (res.eta_ref if res.config.attitude_reference == "command-filter-output"
                   else None)
        written.append(plots.plot_attitude(
            res.t, res.eta_d, res.eta, out / "fig6_attitude.png", eta_ref=tracked,
            title="Euler angles and their error (Figure 6)" + tag))
        written.append(plots.plot_thrust_torques(
            res.t, res.thrust_cmd, res.torque_cmd, out / "fig7_thrust_torques.png",
            thrust_applied=res.thrust_applied, torques_applied=res.torque_applied,
            title="Thrust and torques (Figure 7)" + tag))
    return written


__all__ = [
    "PAPER_ERROR_AT_5S_M",
    "PAPER_THRUST_AS_PRINTED",
    "PAPER_TORQUE_RANGE_N_M",
    "READINGS",
    "READING_NAMES",
    "Reading",
    "ReplicationConfig",
    "ReplicationResult",
    "config_for_reading",
    "default_config",
    "reading_of",
    "run",
    "summarize",
    "write_outputs",
]

