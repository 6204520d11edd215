"""The ground truth as a PX4 ULog (``ibsmc-sim --truth-ulog``), for PlotJuggler, Flight
Review and pyulog: PX4 SITL's ground-truth topics, written from the truth CSV when the
mock stops (a crash that leaves the CSV leaves what the ULog needs).

The format is written by the wire package's ULog encoder
(:mod:`ibsmc_offboard.ulogformat`, from the format's specification), as the MAVLink
frames are by its codec: a file format is shared as the wire is, a reading of PX4 is not.
What is logged is the mock's own: the topics and their numbers are PX4's, the mock's
knowledge: ``vehicle_local_position_groundtruth`` (msg/VehicleLocalPosition.msg's
fields, a subset), ``vehicle_attitude_groundtruth`` (msg/VehicleAttitude.msg),
``vehicle_angular_velocity_groundtruth`` (msg/VehicleAngularVelocity.msg),
``vehicle_status`` (msg/VehicleStatus.msg: ``nav_state`` NAVIGATION_STATE_*,
``arming_state`` ARMING_STATE_*), and the mock's ``ibsmc_rotors`` (rotor speeds).
"""

from __future__ import annotations

import csv
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from ibsmc_offboard.ulogformat import Field, ULogWriter

#: PX4 msg/VehicleStatus.msg NAVIGATION_STATE_* by the mode's PX4 name
NAV_STATE = {"MANUAL": 0, "ALTCTL": 1, "POSCTL": 2, "AUTO.MISSION": 3, "AUTO.LOITER": 4,
             "AUTO.RTL": 5, "POSCTL.SLOW": 6, "ACRO": 10, "TERMINATION": 13, "OFFBOARD": 14,
             "STABILIZED": 15, "AUTO.TAKEOFF": 17, "AUTO.LAND": 18,
             "AUTO.FOLLOW_TARGET": 19, "AUTO.PRECLAND": 20, "POSCTL.ORBIT": 21,
             "AUTO.VTOL_TAKEOFF": 22}
#: msg/VehicleStatus.msg ARMING_STATE_STANDBY, ARMING_STATE_ARMED
ARMING_STATE_STANDBY, ARMING_STATE_ARMED = 1, 2

TOPICS: dict[str, list[Field]] = {
    "vehicle_local_position_groundtruth": [
        ("uint64_t", "timestamp"), ("uint64_t", "timestamp_sample"), ("bool", "xy_valid"),
        ("bool", "z_valid"), ("bool", "v_xy_valid"), ("bool", "v_z_valid"), ("float", "x"),
        ("float", "y"), ("float", "z"), ("float", "vx"), ("float", "vy"), ("float", "vz"),
        ("float", "heading"), ("bool", "xy_global"), ("bool", "z_global"),
        ("double", "ref_lat"), ("double", "ref_lon"), ("float", "ref_alt")],
    "vehicle_attitude_groundtruth": [("uint64_t", "timestamp"),
                                     ("uint64_t", "timestamp_sample"), ("float[4]", "q")],
    "vehicle_angular_velocity_groundtruth": [("uint64_t", "timestamp"),
                                             ("uint64_t", "timestamp_sample"),
                                             ("float[3]", "xyz")],
    "vehicle_status": [("uint64_t", "timestamp"), ("uint8_t", "nav_state"),
                       ("uint8_t", "arming_state"), ("bool", "failsafe")],
    "ibsmc_rotors": [("uint64_t", "timestamp"), ("float[4]", "rotor_rad_s")],
}


#: the truth CSV's columns this conversion reads (:data:`sitl_mock.truth.COLUMNS`)
_NEEDED = ("time_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s", "q_w",
           "q_x", "q_y", "q_z", "p_rad_s", "q_rad_s", "r_rad_s", "mode", "armed",
           "rotor0_rad_s", "rotor1_rad_s", "rotor2_rad_s", "rotor3_rad_s")


def _floats(row: dict[str, str], *keys: str) -> list[float]:
    out = []
    for k in keys:
        try:
            out.append(float(row[k]))
        except (KeyError, TypeError, ValueError):
            out.append(math.nan)
    return out


def truth_to_ulog(csv_path: str | Path, ulog_path: str | Path,
                  home: tuple[float, float, float] | None = None) -> int:
    """Convert the truth CSV (:mod:`sitl_mock.truth`'s columns) to a ULog; the rows
    written."""
    with open(csv_path, encoding="utf-8", newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in _NEEDED if c not in (reader.fieldnames or ())]
        if missing:     # before the ULog is created: a wrong file writes nothing
            raise ValueError(f"{csv_path}:1: not an ibsmc-sim truth CSV (no column "
                             f"{', '.join(missing)})")
        rows = [r for r in reader if r.get("armed") not in (None, "")]
    t0 = int(round(float(rows[0]["time_s"]) * 1e6)) if rows else 0
    ref = home if home is not None else (math.nan, math.nan, math.nan)
    has_ref = home is not None
    with open(ulog_path, "wb") as out:
        w = ULogWriter(out, t0)
        w.info("char", "sys_name", "ibsmc-sim")
        w.info("char", "ver_hw", "IBSMC_MOCK")
        w.info("char", "ibsmc_log", "truth")
        for name, fields in TOPICS.items():
            w.topic(name, fields)
        w.start_data()
        last = None
        for r in rows:
            t = int(round(float(r["time_s"]) * 1e6))
            q = _floats(r, "q_w", "q_x", "q_y", "q_z")
            yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
            w.data("vehicle_local_position_groundtruth", t, t, True, True, True, True,
                   *_floats(r, "north_m", "east_m", "down_m"),
                   *_floats(r, "vn_m_s", "ve_m_s", "vd_m_s"), yaw, has_ref, has_ref, *ref)
            w.data("vehicle_attitude_groundtruth", t, t, *q)
            w.data("vehicle_angular_velocity_groundtruth", t, t,
                   *_floats(r, "p_rad_s", "q_rad_s", "r_rad_s"))
            mode, armed = r["mode"], r["armed"] == "1"
            if (mode, armed) != last:
                w.data("vehicle_status", t, NAV_STATE.get(mode, 255),
                       ARMING_STATE_ARMED if armed else ARMING_STATE_STANDBY, False)
                w.text(t, f"mode {mode}, {'armed' if armed else 'disarmed'}")
                last = (mode, armed)
            w.data("ibsmc_rotors", t, *_floats(r, "rotor0_rad_s", "rotor1_rad_s",
                                               "rotor2_rad_s", "rotor3_rad_s"))
    return len(rows)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sitl_mock.truthulog TRUTH.csv OUT.ulg``: a truth CSV (``ibsmc-sim
    --truth``, one a crash left too) as the ULog ``--truth-ulog`` writes, without a home
    (the reference latitude, longitude and altitude NaN)."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m sitl_mock.truthulog",
                                description="convert ibsmc-sim's truth CSV to a ULog")
    p.add_argument("csv", type=Path)
    p.add_argument("ulog", type=Path)
    args = p.parse_args(argv)
    try:
        n = truth_to_ulog(args.csv, args.ulog)
    except (OSError, ValueError, KeyError, csv.Error) as exc:
        print(f"truthulog: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {n} rows to {args.ulog}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
