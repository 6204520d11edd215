"""ULog out: a flight log (``ibsmc-fly --ulog``) written as a PX4 ULog, for PlotJuggler,
Flight Review and pyulog. The format's encoder is :mod:`ibsmc_offboard.ulogformat` (the
mock writes its ground truth with it too, ``sitl_mock/truthulog.py``); what is logged is
this module's.

Topics and fields are PX4's where PX4 has them (``msg/*.msg`` in PX4-Autopilot, the
subset that a flight log holds): ``vehicle_local_position`` (x, y, z, vx, vy, vz, heading,
the ``*_valid`` flags, the reference ``ref_lat/lon/alt``), ``trajectory_setpoint``
(position, velocity, acceleration, yaw), ``vehicle_attitude`` (q),
``vehicle_attitude_setpoint`` (q_d, thrust_body: ``[0, 0, -thrust]``), ``vehicle_status``
(nav_state, arming_state, failsafe), ``hover_thrust_estimate`` (hover_thrust). The
IB-SMC's own terms are the ``ibsmc_status`` topic (phase as its index in
:data:`~ibsmc_offboard.flightlog.PHASES`, waypoint_index, commanded acceleration alpha4,
S2, chi, thrust in N, saturated). ``vehicle_status`` is derived from the logged phase:
the flight log does not record PX4's own mode (OFFBOARD while ``ibsmc-fly`` flies;
AUTO_MISSION for a controller of the registry that lets PX4 fly the mission,
:attr:`~ibsmc_offboard.flight.controllers.ControllerKind.runs_mission`; ``failsafe`` rows,
flown by PX4, as AUTO_LOITER with failsafe set). The registry is a floor below: this
module reads flights, as :mod:`ibsmc_offboard.report` does.

Converted after the flight from the CSV rows (:func:`csv_to_ulog`), so a crash that leaves
the CSV leaves what a ULog needs: ``python -m ibsmc_offboard.ulogwrite LOG.csv OUT.ulg``.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

from . import __version__
from .fileio import make_parent
from .flight.controllers import CONTROLLERS
from .flightlog import PHASES, read_flight_log
from .frames import euler_to_quat
from .ulogformat import Field, ULogWriter

#: msg/VehicleStatus.msg NAVIGATION_STATE_* and ARMING_STATE_*
NAV_STATE = {"MANUAL": 0, "ALTCTL": 1, "POSCTL": 2, "AUTO.MISSION": 3, "AUTO.LOITER": 4,
             "AUTO.RTL": 5, "POSCTL.SLOW": 6, "ACRO": 10, "TERMINATION": 13, "OFFBOARD": 14,
             "STABILIZED": 15, "AUTO.TAKEOFF": 17, "AUTO.LAND": 18,
             "AUTO.FOLLOW_TARGET": 19, "AUTO.PRECLAND": 20, "POSCTL.ORBIT": 21,
             "AUTO.VTOL_TAKEOFF": 22}
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2

# The topics, their fields in PX4's order (a subset of each msg/*.msg)
LOCAL_POSITION: list[Field] = [
    ("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("bool", "xy_valid"),
    ("bool", "z_valid"), ("bool", "v_xy_valid"), ("bool", "v_z_valid"), ("float", "x"),
    ("float", "y"), ("float", "z"), ("float", "vx"), ("float", "vy"), ("float", "vz"),
    ("float", "heading"), ("bool", "xy_global"), ("bool", "z_global"),
    ("double", "ref_lat"), ("double", "ref_lon"), ("float", "ref_alt")]
TRAJECTORY_SETPOINT: list[Field] = [
    ("uint64_t", "timestamp"), ("float[3]", "position"), ("float[3]", "velocity"),
    ("float[3]", "acceleration"), ("float[3]", "jerk"), ("float", "yaw"),
    ("float", "yawspeed")]
ATTITUDE: list[Field] = [("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"),
                         ("float[4]", "q")]
ATTITUDE_SETPOINT: list[Field] = [("uint64_t", "timestamp"), ("float[4]", "q_d"),
                                  ("float[3]", "thrust_body")]
STATUS: list[Field] = [("uint64_t", "timestamp"), ("uint8_t", "nav_state"),
                       ("uint8_t", "arming_state"), ("bool", "failsafe")]
HOVER: list[Field] = [("uint64_t", "timestamp"), ("float", "hover_thrust"), ("bool", "valid")]
IBSMC: list[Field] = [("uint64_t", "timestamp"), ("uint8_t", "phase"),
                      ("int16_t", "waypoint_index"), ("float[3]", "a_cmd"),
                      ("float[3]", "s2"), ("float[3]", "chi"), ("float", "thrust_n"),
                      ("bool", "saturated")]


def _f(row: Mapping[str, Any], key: str) -> float:
    try:
        return float(row[key])
    except (KeyError, TypeError, ValueError):
        return math.nan


def _vec(row: Mapping[str, Any], *keys: str) -> list[float]:
    return [_f(row, k) for k in keys]


def _header(w: ULogWriter, metadata: Mapping[str, Any], what: str) -> None:
    w.info("char", "sys_name", "ibsmc-offboard")
    w.info("char", "ver_hw", "IBSMC_MOCK" if what == "truth" else "IBSMC_OFFBOARD")
    w.info("char", "ver_sw", __version__)
    w.info("char", "ibsmc_log", what)
    if metadata:
        w.info("char", "ibsmc_metadata", json.dumps(metadata, default=str))
    if metadata.get("controller"):
        w.info("char", "ibsmc_controller", str(metadata["controller"]))
    params = metadata.get("params")
    if isinstance(params, Mapping):
        for k, v in sorted(params.items()):
            if isinstance(v, (int, float)) and not isinstance(v, bool) and len(k) <= 16:
                w.param(k, v)


def write_flight_ulog(out: BinaryIO, rows: Iterable[Mapping[str, Any]],
                      metadata: Mapping[str, Any]) -> int:
    """The flight log's rows (and its metadata line) as a ULog; the rows written."""
    rows = list(rows)
    t0 = int(rows[0]["time_boot_ms"]) * 1000 if rows else 0
    w = ULogWriter(out, t0)
    _header(w, metadata, "flight")
    for name, fields in (("vehicle_local_position", LOCAL_POSITION),
                         ("trajectory_setpoint", TRAJECTORY_SETPOINT),
                         ("vehicle_attitude", ATTITUDE),
                         ("vehicle_attitude_setpoint", ATTITUDE_SETPOINT),
                         ("vehicle_status", STATUS), ("hover_thrust_estimate", HOVER),
                         ("ibsmc_status", IBSMC)):
        w.topic(name, fields)
    origin = metadata.get("origin") if isinstance(metadata.get("origin"), Mapping) else {}
    assert isinstance(origin, Mapping)
    ref = (_f(origin, "lat_deg"), _f(origin, "lon_deg"), _f(origin, "alt_m"))
    has_ref = all(math.isfinite(x) for x in ref)
    nan3 = [math.nan] * 3
    last_phase = None
    for r in rows:
        t = int(r["time_boot_ms"]) * 1000
        pos = _vec(r, "north_m", "east_m", "down_m")
        vel = _vec(r, "vn_m_s", "ve_m_s", "vd_m_s")
        ok = all(math.isfinite(x) for x in pos)
        w.data("vehicle_local_position", t, t, ok, ok, ok, ok, *pos, *vel, _f(r, "yaw_rad"),
               has_ref, has_ref, *ref)
        w.data("trajectory_setpoint", t, *_vec(r, "north_d_m", "east_d_m", "down_d_m"),
               *_vec(r, "vn_d_m_s", "ve_d_m_s", "vd_d_m_s"),
               *_vec(r, "an_d_m_s2", "ae_d_m_s2", "ad_d_m_s2"), *nan3,
               _f(r, "yaw_sp_rad"), math.nan)
        att = _vec(r, "roll_rad", "pitch_rad", "yaw_rad")
        q = list(euler_to_quat(*att)) if all(math.isfinite(x) for x in att) else [math.nan] * 4
        w.data("vehicle_attitude", t, t, *q)
        thrust = _f(r, "thrust_sp_norm")
        w.data("vehicle_attitude_setpoint", t, *_vec(r, "q_sp_w", "q_sp_x", "q_sp_y", "q_sp_z"),
               0.0, 0.0, -thrust)
        phase = str(r["phase"])
        if phase != last_phase:
            w.data("vehicle_status", t, *_status(phase, str(r.get("controller") or "")))
            w.text(t, f"phase: {phase}")
            last_phase = phase
        hover = _f(r, "hover_thrust_norm")
        w.data("hover_thrust_estimate", t, hover, math.isfinite(hover))
        wi = int(r.get("waypoint_index") or -1) if r.get("waypoint_index") != "" else -1
        w.data("ibsmc_status", t, PHASES.index(phase) if phase in PHASES else 255,
               max(-32768, min(32767, wi)),
               *_vec(r, "an_cmd_m_s2", "ae_cmd_m_s2", "ad_cmd_m_s2"),
               *_vec(r, "s2_n", "s2_e", "s2_d"), *_vec(r, "chi_n", "chi_e", "chi_d"),
               _f(r, "thrust_sp_n"), bool(int(r.get("saturated") or 0)))
    return len(rows)


def _status(phase: str, controller: str) -> tuple[int, int, bool]:
    """(nav_state, arming_state, failsafe) a logged phase implies (module docstring)."""
    if phase == "preflight" or phase == "landed":
        return NAV_STATE["OFFBOARD" if phase == "landed" else "AUTO.LOITER"], \
            ARMING_STATE_DISARMED, False
    if phase == "failsafe":
        return NAV_STATE["AUTO.LOITER"], ARMING_STATE_ARMED, True
    kind = CONTROLLERS.get(controller)
    if kind is not None and kind.runs_mission:     # PX4 flies the mission itself
        return NAV_STATE["AUTO.MISSION"], ARMING_STATE_ARMED, False
    return NAV_STATE["OFFBOARD"], ARMING_STATE_ARMED, False


def csv_to_ulog(csv_path: str | Path, ulog_path: str | Path) -> int:
    """Convert ``ibsmc-fly``'s flight log CSV to a ULog; the rows written."""
    log = read_flight_log(csv_path)
    with open(make_parent(ulog_path), "wb") as out:
        return write_flight_ulog(out, log.rows, log.metadata)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ibsmc_offboard.ulogwrite LOG.csv OUT.ulg``: a flight log as a ULog (the
    mock's truth CSV is the mock's to convert: ``python -m sitl_mock.truthulog``)."""
    import argparse

    from .errors import IbsmcError

    p = argparse.ArgumentParser(prog="python -m ibsmc_offboard.ulogwrite",
                                description="convert ibsmc-fly's flight log CSV to a ULog")
    p.add_argument("csv", type=Path)
    p.add_argument("ulog", type=Path)
    args = p.parse_args(argv)
    try:
        n = csv_to_ulog(args.csv, args.ulog)
    except (IbsmcError, OSError, ValueError, KeyError) as exc:
        print(f"ulogwrite: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {n} rows to {args.ulog}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
