"""The mock's PX4 controllers against PX4's own C++ output (tests/data/px4_golden/).

PX4-Autopilot a70a558's ``ControlMath``, ``PositionControl``, ``AttitudeControl`` and
``RateControl`` were compiled in double (``px4_f64``) and run on recorded inputs; the data's
README gives every field. Every line of every file is read and compared with the mock's own
implementation (:mod:`sitl_mock.px4_math`, :mod:`sitl_mock.position_control`,
:mod:`sitl_mock.control`): every in-range case within 1e-9 absolute, and every corner case
either within 1e-9 too or listed in :data:`KNOWN_DEPARTURES` with its reason.

The data is a copy inside the repository (CI runs on a clean clone); when the shared
reference it was copied from is present beside the repository, the copy must be identical.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sitl_mock.control import AttitudeControl, RateControl
from sitl_mock.position_control import (
    PositionControl,
    PositionParams,
    VelocityDerivative,
    clamp_dt,
    configure,
)
from sitl_mock.px4_math import constrain_xy, limit_tilt, thrust_to_attitude

REPO = Path(__file__).resolve().parents[2]
GOLDEN = REPO / "tests" / "data" / "px4_golden"
SHARED = REPO.parent / "shared" / "reference" / "px4_golden"
TOL = 1e-9

#: the files and their line counts (the data README's table)
FILES = {"constrain_xy.jsonl": 400, "limit_tilt.jsonl": 400, "thrust_to_attitude.jsonl": 390,
         "attitude_control.jsonl": 380, "position_control_step.jsonl": 332,
         "position_control_sequence.jsonl": 5, "rate_control_sequence.jsonl": 7}

#: corner-case labels where the mock knowingly differs from ``px4_f64``, with the reason.
#: Empty: every corner case of the data is reproduced. A label here that the mock matches
#: fails the test too (:func:`test_known_departures_are_real`).
KNOWN_DEPARTURES: dict[tuple[str, str], str] = {}


def _lines(name: str) -> Iterator[dict[str, Any]]:
    with (GOLDEN / name).open(encoding="utf-8") as f:
        for line in f:
            yield json.loads(line)


def _close(got: Any, want: Any, tol: float = TOL) -> bool:
    """Element-wise within ``tol``; NaN matches NaN; bools and lists compared as such."""
    if isinstance(want, bool) or isinstance(got, bool):
        return bool(got) == bool(want)
    if isinstance(want, (list, tuple)):
        return len(got) == len(want) and all(_close(g, w, tol) for g, w in
                                             zip(got, want, strict=True))
    g, w = float(got), float(want)
    if math.isnan(w) or math.isnan(g):
        return math.isnan(w) and math.isnan(g)
    return abs(g - w) <= tol


def _q_close(got: Any, want: Any) -> bool:
    """Quaternions as the same attitude: q and -q (the data README, behaviour 4)."""
    return _close(got, want) or _close([-x for x in got], want)


# ------------------------------------------------------------------ the models under test

def run_constrain_xy(inp: dict[str, Any]) -> dict[str, Any]:
    v0, v1 = inp["v0"], inp["v1"]
    return {"result": list(constrain_xy((v0[0], v0[1]), (v1[0], v1[1]), inp["max"]))}


def run_limit_tilt(inp: dict[str, Any]) -> dict[str, Any]:
    b, w = inp["body_unit"], inp["world_unit"]
    return {"body_unit": list(limit_tilt((b[0], b[1], b[2]), (w[0], w[1], w[2]),
                                         inp["max_angle"]))}


def run_thrust_to_attitude(inp: dict[str, Any]) -> dict[str, Any]:
    t = inp["thr_sp"]
    q, tz = thrust_to_attitude((t[0], t[1], t[2]), inp["yaw_sp"])
    return {"q_d": list(q), "thrust_body_z": tz}


def run_attitude(inp: dict[str, Any]) -> dict[str, Any]:
    p = inp["params"]
    att = AttitudeControl(p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"], p["MC_YAW_WEIGHT"],
                          (p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"], p["MC_YAWRATE_MAX"]))
    q, qd = inp["q"], inp["q_d"]
    rates = att.update((q[0], q[1], q[2], q[3]), (qd[0], qd[1], qd[2], qd[3]),
                       inp["yawspeed_setpoint"])
    return {"rates_sp": list(rates)}


def _pos_params(p: dict[str, Any]) -> PositionParams:
    return PositionParams(
        xy_p=p["MPC_XY_P"], z_p=p["MPC_Z_P"], xy_vel_p=p["MPC_XY_VEL_P_ACC"],
        xy_vel_i=p["MPC_XY_VEL_I_ACC"], xy_vel_d=p["MPC_XY_VEL_D_ACC"],
        z_vel_p=p["MPC_Z_VEL_P_ACC"], z_vel_i=p["MPC_Z_VEL_I_ACC"], z_vel_d=p["MPC_Z_VEL_D_ACC"],
        xy_vel_max=p["MPC_XY_VEL_MAX"], z_vel_max_up=p["MPC_Z_VEL_MAX_UP"],
        z_vel_max_dn=p["MPC_Z_VEL_MAX_DN"],
        tilt_max_rad=p["MPC_TILTMAX_AIR"] * math.pi / 180.0,
        thr_min=p["MPC_THR_MIN"], thr_max=p["MPC_THR_MAX"], thr_hover=p["MPC_THR_HOVER"],
        thr_xy_margin=p["MPC_THR_XY_MARG"], veld_lp_hz=p["MPC_VELD_LP"],
        acc_decouple=bool(p["MPC_ACC_DECOUPLE"]))


def _v3(v: list[float]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _pos_step(ctl: PositionControl, deriv: VelocityDerivative, params: PositionParams,
              step: dict[str, Any]) -> dict[str, Any]:
    """One ``MulticopterPositionControl::Run`` iteration as the data's driver runs it."""
    if "hover_thrust_update" in step:
        ctl.update_hover_thrust(step["hover_thrust_update"])
    dt = clamp_dt(step["dt"])
    est, sp = step["estimate"], step["setpoint"]
    vel = _v3(est["velocity"])
    vel_dot = deriv.update(vel, dt, params.veld_lp_hz)
    ctl.set_state(_v3(est["position"]), vel, vel_dot, est["yaw"])
    ctl.set_input_setpoint(_v3(sp["position"]), _v3(sp["velocity"]), _v3(sp["acceleration"]),
                           sp["yaw"])
    valid = ctl.input_valid()
    ok = ctl.update(dt)
    q_d, tz = ctl.attitude_setpoint()
    return {"input_valid": valid, "update_ok": ok, "acceleration": list(ctl.acc_sp),
            "thrust": list(ctl.thr_sp), "velocity_sp": list(ctl.vel_sp), "yaw_sp": ctl.yaw_sp,
            "q_d": list(q_d), "thrust_body_z": tz, "vel_int": list(ctl.vel_int),
            "vel_dot": list(vel_dot)}


def _fresh_position(params: PositionParams) -> PositionControl:
    ctl = PositionControl()
    configure(ctl, params)
    ctl.set_hover_thrust(params.thr_hover)
    return ctl


def run_position_step(inp: dict[str, Any]) -> dict[str, Any]:
    params = _pos_params(inp["params"])
    ctl = _fresh_position(params)
    st = inp["state"]
    ctl.vel_int = _v3(st["vel_int"])
    deriv = VelocityDerivative()
    if st["derivative_initialized"]:
        deriv.initialized = True
        deriv.u_prev = _v3(st["velocity_prev"])
        deriv.state = _v3(st["vel_dot_prev"])
    return _pos_step(ctl, deriv, params, {"dt": inp["dt"], "estimate": inp["estimate"],
                                          "setpoint": inp["setpoint"]})


def run_position_sequence(line: dict[str, Any]) -> list[dict[str, Any]]:
    params = _pos_params(line["params"])
    ctl = _fresh_position(params)
    deriv = VelocityDerivative()
    return [_pos_step(ctl, deriv, params, s) for s in line["steps"]]


def run_rate_sequence(line: dict[str, Any]) -> list[dict[str, Any]]:
    p = line["params"]
    rc = RateControl()
    axes = ("ROLL", "PITCH", "YAW")
    rc.set_gains(tuple(p[f"MC_{a}RATE_P"] for a in axes),  # type: ignore[arg-type]
                 tuple(p[f"MC_{a}RATE_I"] for a in axes),  # type: ignore[arg-type]
                 tuple(p[f"MC_{a}RATE_D"] for a in axes),  # type: ignore[arg-type]
                 tuple(p[f"MC_{a}RATE_FF"] for a in axes),  # type: ignore[arg-type]
                 tuple(p[f"MC_{a}RATE_K"] for a in axes),  # type: ignore[arg-type]
                 (p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]),
                 p["MC_YAW_TQ_CUTOFF"])
    rc.dgyro_cutoff_hz = p["IMU_DGYRO_CUTOFF"]
    rc.filter_sample_rate_hz = p["filter_sample_rate_hz"]
    out = []
    for s in line["steps"]:
        rc.sat_pos = list(s["saturation_positive"])
        rc.sat_neg = list(s["saturation_negative"])
        torque = rc.update(_v3(s["rates"]), _v3(s["rates_sp"]), s["dt"], s["landed"])
        out.append({"torque_sp": list(torque), "rate_int": list(rc.integral),
                    "angular_accel": list(rc._accel)})
    return out


# ------------------------------------------------------------------ comparing

_INVALID_FIELDS = ("input_valid", "update_ok", "vel_int", "vel_dot")


def _mismatch(got: dict[str, Any], want: dict[str, Any]) -> list[str]:
    """The fields of ``want`` that ``got`` misses (quaternions sign-aligned; for a step
    with ``input_valid`` false only the fields that carry meaning, the data's rule)."""
    fields = list(want)
    if want.get("input_valid") is False:
        fields = [f for f in fields if f in _INVALID_FIELDS]
    bad = []
    for f in fields:
        ok = _q_close(got[f], want[f]) if f == "q_d" else _close(got[f], want[f])
        if not ok:
            bad.append(f"{f}: got {got[f]!r}, PX4 {want[f]!r}")
    return bad


_SINGLE = {"constrain_xy.jsonl": run_constrain_xy, "limit_tilt.jsonl": run_limit_tilt,
           "thrust_to_attitude.jsonl": run_thrust_to_attitude,
           "attitude_control.jsonl": run_attitude,
           "position_control_step.jsonl": run_position_step}
_SEQUENCE = {"position_control_sequence.jsonl": run_position_sequence,
             "rate_control_sequence.jsonl": run_rate_sequence}


def _results(name: str) -> Iterator[tuple[dict[str, Any], list[str]]]:
    """(line, mismatches) for every line of a file (a sequence: all its steps)."""
    for line in _lines(name):
        if name in _SINGLE:
            yield line, _mismatch(_SINGLE[name](line["inputs"]), line["px4_f64"])
        else:
            bad = []
            for k, (got, step) in enumerate(zip(_SEQUENCE[name](line), line["steps"],
                                                strict=True)):
                bad += [f"step {k}: {m}" for m in _mismatch(got, step["px4_f64"])]
            yield line, bad


@pytest.mark.parametrize("name", sorted(FILES))
def test_the_mock_matches_px4_f64(name: str) -> None:
    n = 0
    failures = []
    for line, bad in _results(name):
        n += 1
        key = (name, line["case"])
        if key in KNOWN_DEPARTURES:
            assert line["corner_case"], f"{key}: only a corner case may be a known departure"
            continue
        if bad:
            failures.append(f"line {n} ({line['case']}): {bad[:3]}")
    assert n == FILES[name], f"{name}: read {n} lines"
    assert failures == [], f"{len(failures)} of {n} lines differ:\n" + "\n".join(failures[:8])


def test_known_departures_are_real() -> None:
    """A departure listed but no longer there is a stale excuse: remove it."""
    for (name, case), reason in KNOWN_DEPARTURES.items():
        assert reason
        lines = [bad for line, bad in _results(name) if line["case"] == case]
        assert lines, f"{name}: no case {case!r}"
        assert any(lines), f"{name}: {case!r} now matches PX4; drop it from the list"


def test_every_file_is_read_and_the_copy_is_current() -> None:
    """Every .jsonl beside the README is in :data:`FILES` (a new file cannot be skipped),
    and the copy equals the shared reference when that is present."""
    assert sorted(p.name for p in GOLDEN.glob("*.jsonl")) == sorted(FILES)
    assert (GOLDEN / "README.md").is_file()
    if SHARED.is_dir():
        for p in sorted(SHARED.iterdir()):
            assert (GOLDEN / p.name).read_bytes() == p.read_bytes(), p.name


def test_the_comparison_can_fail() -> None:
    """The checker sees a wrong value, a wrong sign of a vector and a NaN where a number is
    due; q and -q pass, as the same attitude."""
    want = {"result": [1.0, 2.0], "q_d": [0.5, 0.5, 0.5, 0.5]}
    assert _mismatch({"result": [1.0, 2.0], "q_d": [-0.5, -0.5, -0.5, -0.5]}, want) == []
    assert _mismatch({"result": [1.0, 2.0 + 2e-9], "q_d": want["q_d"]}, want)
    assert _mismatch({"result": [1.0, math.nan], "q_d": want["q_d"]}, want)
    assert _mismatch({"result": [1.0, 2.0], "q_d": [0.5, -0.5, 0.5, 0.5]}, want)
