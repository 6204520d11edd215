"""The mock's parameters and PX4's parameter protocol (PARAM_REQUEST_LIST/READ, PARAM_SET).

Names, types and defaults are PX4's (v1.14-v1.16; their *_params.c/yaml), except
where the airframe decides: ``MPC_THR_HOVER`` defaults to the airframe's hover thrust
(weight / maximum thrust), so PX4's linear thrust model is exact for the plant.
PX4 sends INT32 parameters byte-wise: the integer's four bytes in the float field
(:func:`sitl_mock.px4_defs.param_to_wire`); clients that know PX4 (MAVSDK,
QGroundControl) decode it.
The list is sorted by name, as PX4 indexes its used parameters.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from .px4_defs import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32

INT32 = MAV_PARAM_TYPE_INT32
REAL32 = MAV_PARAM_TYPE_REAL32


@dataclass
class Param:
    name: str
    value: float
    ptype: int
    minimum: float = -math.inf
    maximum: float = math.inf


def default_params(system_id: int, hover_thrust: float) -> list[Param]:
    """PX4's defaults for every parameter the mock reads or a client commonly asks for."""
    f, i = REAL32, INT32
    rows: list[tuple[str, float, int, float, float]] = [
        # multicopter position control (PX4 mc_pos_control/*_params.c)
        ("MPC_XY_P", 0.95, f, 0.0, 2.0),
        ("MPC_Z_P", 1.0, f, 0.1, 1.5),
        ("MPC_XY_VEL_P_ACC", 1.8, f, 1.2, 5.0),
        ("MPC_XY_VEL_I_ACC", 0.4, f, 0.0, 60.0),
        ("MPC_XY_VEL_D_ACC", 0.2, f, 0.1, 2.0),
        ("MPC_Z_VEL_P_ACC", 4.0, f, 2.0, 15.0),
        ("MPC_Z_VEL_I_ACC", 2.0, f, 0.2, 3.0),
        ("MPC_Z_VEL_D_ACC", 0.0, f, 0.0, 2.0),
        ("MPC_XY_VEL_MAX", 12.0, f, 0.0, 20.0),
        ("MPC_Z_VEL_MAX_UP", 3.0, f, 0.5, 8.0),
        ("MPC_Z_VEL_MAX_DN", 1.5, f, 0.5, 4.0),
        ("MPC_TILTMAX_AIR", 45.0, f, 20.0, 89.0),
        ("MPC_TILTMAX_LND", 12.0, f, 0.0, 89.0),
        ("MPC_THR_MIN", 0.12, f, 0.05, 1.0),
        ("MPC_THR_MAX", 1.0, f, 0.0, 1.0),
        ("MPC_THR_HOVER", hover_thrust, f, 0.1, 0.8),
        ("MPC_THR_XY_MARG", 0.3, f, 0.0, 0.5),
        ("MPC_VELD_LP", 5.0, f, 0.0, 10.0),
        ("MPC_ACC_DECOUPLE", 1, i, 0, 1),
        ("MPC_TKO_RAMP_T", 3.0, f, 0.1, 10.0),
        ("MPC_TKO_SPEED", 1.5, f, 1.0, 5.0),
        ("MPC_LAND_SPEED", 0.7, f, 0.6, 4.0),
        ("MPC_LAND_ALT1", 10.0, f, 0.0, 122.0),
        ("MPC_LAND_ALT2", 5.0, f, 0.0, 122.0),
        ("MPC_XY_CRUISE", 5.0, f, 3.0, 20.0),
        ("MPC_ACC_HOR", 3.0, f, 2.0, 15.0),
        ("MPC_ACC_UP_MAX", 4.0, f, 1.0, 15.0),
        ("MPC_ACC_DOWN_MAX", 3.0, f, 1.0, 15.0),
        ("MPC_Z_V_AUTO_UP", 3.0, f, 0.5, 8.0),
        ("MPC_Z_V_AUTO_DN", 1.5, f, 0.5, 4.0),
        ("MPC_VEL_MANUAL", 10.0, f, 3.0, 20.0),
        # auto trajectories (FlightTaskAuto, PositionSmoothing)
        ("MPC_JERK_AUTO", 4.0, f, 1.0, 80.0),
        ("MPC_XY_TRAJ_P", 0.5, f, 0.1, 1.0),
        ("MPC_XY_ERR_MAX", 2.0, f, 0.1, 10.0),
        ("MPC_YAW_MODE", 0, i, 0, 4),
        ("MPC_YAWRAUTO_MAX", 45.0, f, 0.0, 360.0),
        ("MPC_MAN_TILT_MAX", 35.0, f, 0.0, 90.0),
        ("MPC_MAN_Y_MAX", 150.0, f, 0.0, 400.0),
        # multicopter attitude and rate control (PX4 AttitudeControl.cpp, rate_control.cpp)
        ("MC_ROLL_P", 6.5, f, 0.0, 12.0),
        ("MC_PITCH_P", 6.5, f, 0.0, 12.0),
        ("MC_YAW_P", 2.8, f, 0.0, 5.0),
        ("MC_YAW_WEIGHT", 0.4, f, 0.0, 1.0),
        ("MC_ROLLRATE_MAX", 220.0, f, 0.0, 1800.0),
        ("MC_PITCHRATE_MAX", 220.0, f, 0.0, 1800.0),
        ("MC_YAWRATE_MAX", 200.0, f, 0.0, 1800.0),
        ("MC_ROLLRATE_P", 0.15, f, 0.01, 0.5),
        ("MC_ROLLRATE_I", 0.2, f, 0.0, 10.0),
        ("MC_ROLLRATE_D", 0.003, f, 0.0, 0.01),
        ("MC_ROLLRATE_FF", 0.0, f, 0.0, 1.0),
        ("MC_ROLLRATE_K", 1.0, f, 0.01, 5.0),
        ("MC_RR_INT_LIM", 0.3, f, 0.0, 1.0),
        ("MC_PITCHRATE_P", 0.15, f, 0.01, 0.6),
        ("MC_PITCHRATE_I", 0.2, f, 0.0, 10.0),
        ("MC_PITCHRATE_D", 0.003, f, 0.0, 0.01),
        ("MC_PITCHRATE_FF", 0.0, f, 0.0, 1.0),
        ("MC_PITCHRATE_K", 1.0, f, 0.01, 5.0),
        ("MC_PR_INT_LIM", 0.3, f, 0.0, 1.0),
        ("MC_YAWRATE_P", 0.2, f, 0.0, 0.6),
        ("MC_YAWRATE_I", 0.1, f, 0.0, 10.0),
        ("MC_YAWRATE_D", 0.0, f, 0.0, 0.01),
        ("MC_YAWRATE_FF", 0.0, f, 0.0, 1.0),
        ("MC_YAWRATE_K", 1.0, f, 0.01, 5.0),
        ("MC_YR_INT_LIM", 0.3, f, 0.0, 1.0),
        ("MC_YAW_TQ_CUTOFF", 2.0, f, 0.0, 10.0),
        # commander (PX4 failsafe/failsafe.cpp, commander_params.c)
        ("COM_OF_LOSS_T", 1.0, f, 0.0, 60.0),
        ("COM_OBL_RC_ACT", 0, i, 0, 7),
        ("COM_DISARM_PRFLT", 10.0, f, -1.0, 20.0),
        ("COM_DISARM_LAND", 2.0, f, -1.0, 20.0),
        ("COM_SPOOLUP_TIME", 1.0, f, 0.0, 30.0),
        ("COM_DL_LOSS_T", 10.0, f, 5.0, 300.0),
        ("COM_OBC_LOSS_T", 5.0, f, 0.0, 60.0),
        ("COM_RC_LOSS_T", 0.5, f, 0.0, 35.0),
        ("COM_RC_IN_MODE", 1, i, 0, 4),           # SITL rcS sets 1 (joystick only)
        ("COM_RC_OVERRIDE", 1, i, 0, 3),
        ("COM_ARM_WO_GPS", 1, i, 0, 1),
        ("COM_FAIL_ACT_T", 5.0, f, 0.0, 25.0),
        ("NAV_DLL_ACT", 0, i, 0, 6),
        ("NAV_RCL_ACT", 2, i, 0, 6),
        ("NAV_MC_ALT_RAD", 0.8, f, 0.05, 200.0),
        # navigator: NAV_ACC_RAD 2 m, RTL_RETURN_ALT 30 m and RTL_DESCEND_ALT 10 m are what
        # ROMFS/px4fmu_common/init.d/rc.mc_defaults sets for multicopters
        # (``param set-default``), not the parameters' own defaults (10, 60 and 30 m)
        ("MIS_TAKEOFF_ALT", 2.5, f, 0.0, 1000.0),
        ("NAV_ACC_RAD", 2.0, f, 0.05, 200.0),
        ("RTL_RETURN_ALT", 30.0, f, 0.0, 1000.0),
        ("RTL_DESCEND_ALT", 10.0, f, 0.0, 1000.0),
        ("RTL_LAND_DELAY", 0.0, f, -1.0, 300.0),
        # estimator gates (src/modules/ekf2/params_gnss.yaml; SITL sets EKF2_REQ_GPS_H 0.5)
        ("EKF2_REQ_EPH", 3.0, f, 0.0, 100.0),
        ("EKF2_REQ_EPV", 5.0, f, 0.0, 100.0),
        ("EKF2_REQ_NSATS", 6, i, 4, 12),
        ("EKF2_REQ_GPS_H", 0.5, f, 0.0, 100.0),
        # mavlink and system
        ("MAV_SYS_ID", system_id, i, 1, 250),
        ("MAV_COMP_ID", 1, i, 1, 250),
        ("MAV_TYPE", 2, i, 0, 22),
        ("MAV_FWDEXTSP", 1, i, 0, 1),
        ("SYS_AUTOSTART", 4001, i, 0, 9999999),
        # battery (3S 5200 mAh, the paper's Table 3)
        ("BAT1_N_CELLS", 3, i, 1, 16),
        ("BAT1_CAPACITY", 5200.0, f, -1.0, 100000.0),
        ("BAT1_V_CHARGED", 4.05, f, 0.0, 5.0),
        ("BAT1_V_EMPTY", 3.6, f, 0.0, 5.0),
    ]
    return [Param(name, float(value), ptype, float(lo), float(hi))
            for name, value, ptype, lo, hi in sorted(rows)]


class ParamStore:
    """Name -> value, with PX4's type per parameter and change callbacks.

    Values are floats; INT32 parameters hold integral floats. :meth:`set` returns False
    for an unknown name and clamps nothing: PX4 stores out-of-range values with a warning,
    so does the mock (the range is only metadata here).
    """

    def __init__(self, params: Iterable[Param]) -> None:
        self._params: dict[str, Param] = {}
        for p in params:
            self._params[p.name] = p
        self._names = sorted(self._params)
        self._index = {n: k for k, n in enumerate(self._names)}
        self._listeners: list[Callable[[str, float], None]] = []

    def __contains__(self, name: str) -> bool:
        return name in self._params

    def __len__(self) -> int:
        return len(self._names)

    def names(self) -> list[str]:
        return list(self._names)

    def get(self, name: str) -> float:
        return self._params[name].value

    def get_int(self, name: str) -> int:
        return int(round(self._params[name].value))

    def param(self, name: str) -> Param:
        return self._params[name]

    def index_of(self, name: str) -> int:
        return self._index[name]

    def by_index(self, index: int) -> Param | None:
        if 0 <= index < len(self._names):
            return self._params[self._names[index]]
        return None

    def on_change(self, callback: Callable[[str, float], None]) -> None:
        self._listeners.append(callback)

    def set(self, name: str, value: float) -> bool:
        """Store ``value`` (rounded for INT32); False if the name is unknown or not finite."""
        p = self._params.get(name)
        if p is None or not math.isfinite(value):
            return False
        value = float(round(value)) if p.ptype == INT32 else float(value)
        if value == p.value:
            return True
        p.value = value
        for cb in self._listeners:
            cb(name, value)
        return True
