"""The controllers a flight can be flown with, behind one :class:`Controller` protocol,
and their registry :data:`CONTROLLERS`, the one list of their names: the command line's
choices, the configuration's check, the uplink budget, the preflight's streams and the
report's labels all read it, and the preflight builds the law from its entry
(:attr:`ControllerKind.build`). A new law is its class and one :func:`register` call
(tests/unit/test_controller_registry.py flies one).

- ``ibsmc``: :class:`IbsmcControl`, the IB-SMC position loop and allocation
  (:class:`~ibsmc_offboard.flightcontrol.IbsmcOffboardController`, docs/math.md) sending
  SET_ATTITUDE_TARGET for PX4's attitude loop;
- ``px4``: :class:`Px4PassThrough`, the reference passed through as
  SET_POSITION_TARGET_LOCAL_NED for PX4's own cascade (the P-PID of
  MulticopterPositionControl);
- ``px4-mission``: no setpoints at all, PX4's navigator flies an uploaded mission
  (:mod:`.mission_mode`); :data:`CONTROLLERS` says so.

Each setpoint comes out as a command (:class:`AttitudeCommand`, :class:`PositionCommand`)
that knows its envelope check, its MAVLink message and its log columns.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol, cast

from ..flightcontrol import (
    AttitudeSetpoint,
    Envelope,
    IbsmcOffboardController,
    PositionSetpoint,
    ReferenceSample,
    check_attitude_setpoint,
    check_position_setpoint,
    position_setpoint,
    tilt_of_quat,
)
from ..frames import quat_to_euler, quat_to_matrix
from ..mavlink.px4 import ATTITUDE_THRUST_MASK
from ..paramtypes import Airframe, Gains
from ..vehicle import AttitudeSample, AttitudeTargetSample, PositionSample

MAV_FRAME_LOCAL_NED = 1
POSITION_MASK_YAW_RATE_IGNORE = 2048

#: the log columns of a setpoint (docs/contracts.md), NaN when a controller has none
SETPOINT_COLUMNS = (
    "an_cmd_m_s2", "ae_cmd_m_s2", "ad_cmd_m_s2", "roll_sp_rad", "pitch_sp_rad",
    "yaw_sp_rad", "q_sp_w", "q_sp_x", "q_sp_y", "q_sp_z", "thrust_sp_norm",
    "thrust_sp_n", "hover_thrust_norm", "s2_n", "s2_e", "s2_d", "chi_n", "chi_e", "chi_d")


#: A reference sample as the tracker gives it: a trajectory's
#: (:class:`ibsmc_offboard.trajectory.Sample`), a hold's or a descent's
#: (:class:`~ibsmc_offboard.trajectory.HoldReference`): what the controllers read of it
Reference = ReferenceSample


@dataclass(frozen=True)
class ControlInput:
    """What a controller computes a setpoint from: the reference, the estimate and how
    the tracker wants it flown (ground idle, integration, the touchdown zone)."""

    ref: Reference                   # a trajectory sample, HoldReference or descent sample
    position: PositionSample
    attitude: AttitudeSample
    attitude_target: AttitudeTargetSample | None
    dt: float
    idle: bool                       # ground idle at idle_p / idle_yaw
    idle_p: tuple[float, float, float]
    idle_yaw: float
    integrate: bool
    airborne: bool
    low: bool                        # the touchdown zone (tilt limited, xy integrals frozen)
    tilt_land_rad: float
    #: the estimator resets' offset (PX4's frame = the flight's + this)
    offset: tuple[float, float, float]


class Command(Protocol):
    """A setpoint ready to send."""

    @property
    def yaw_rad(self) -> float: ...

    @property
    def setpoint(self) -> AttitudeSetpoint | PositionSetpoint: ...

    def check(self, envelope: Envelope) -> str | None:
        """Why it must not be sent (outside the envelope), or None."""

    def message(self, mav: Any, time_boot_ms: int, target_system: int,
                target_component: int) -> Any:
        """Its MAVLink message."""

    def columns(self) -> dict[str, Any]:
        """Its log columns (:data:`SETPOINT_COLUMNS` and ``saturated``)."""


@dataclass(frozen=True)
class AttitudeCommand:
    """SET_ATTITUDE_TARGET: attitude and thrust, body rates ignored."""

    setpoint: AttitudeSetpoint

    @property
    def yaw_rad(self) -> float:
        return self.setpoint.yaw_rad

    def check(self, envelope: Envelope) -> str | None:
        return check_attitude_setpoint(self.setpoint, envelope)

    def message(self, mav: Any, time_boot_ms: int, target_system: int,
                target_component: int) -> Any:
        sp = self.setpoint
        q = sp.q_ned_frd
        return mav.set_attitude_target_encode(
            time_boot_ms & 0xFFFFFFFF, target_system, target_component, ATTITUDE_THRUST_MASK,
            [q[0], q[1], q[2], q[3]], 0.0, 0.0, 0.0, sp.thrust_norm)

    @staticmethod
    def longest_message(mav: Any) -> Any:
        """The message at its longest (every field non-zero, so nothing is trimmed from a
        MAVLink 2 payload): the uplink budget's unit."""
        return mav.set_attitude_target_encode(1, 1, 1, 7, [0.9, 0.1, 0.1, 0.1], 0.1, 0.1,
                                              0.1, 0.5)

    def columns(self) -> dict[str, Any]:
        sp = self.setpoint
        q = sp.q_ned_frd
        return {
            "an_cmd_m_s2": sp.a_cmd_ned[0], "ae_cmd_m_s2": sp.a_cmd_ned[1],
            "ad_cmd_m_s2": sp.a_cmd_ned[2],
            "roll_sp_rad": sp.roll_rad, "pitch_sp_rad": sp.pitch_rad, "yaw_sp_rad": sp.yaw_rad,
            "q_sp_w": q[0], "q_sp_x": q[1], "q_sp_y": q[2], "q_sp_z": q[3],
            "thrust_sp_norm": sp.thrust_norm, "thrust_sp_n": sp.thrust_n,
            "hover_thrust_norm": sp.hover_thrust_norm,
            "s2_n": sp.s2[0], "s2_e": sp.s2[1], "s2_d": sp.s2[2],
            "chi_n": sp.chi[0], "chi_e": sp.chi[1], "chi_d": sp.chi[2],
            "saturated": sp.saturated,
        }


@dataclass(frozen=True)
class PositionCommand:
    """SET_POSITION_TARGET_LOCAL_NED: position, velocity, acceleration and yaw (yaw rate
    ignored). PX4 flies it in its own (estimator) frame: the flight's frame + ``offset``
    (the estimator resets re-based, :mod:`ibsmc_offboard.estimate`). Its log columns are
    PX4's attitude target as PX4 reports it (``target``)."""

    setpoint: PositionSetpoint
    offset: tuple[float, float, float]
    target: AttitudeTargetSample | None
    hover_thrust_norm: float
    weight_n: float

    @property
    def yaw_rad(self) -> float:
        return self.setpoint.yaw_rad

    def check(self, envelope: Envelope) -> str | None:
        return check_position_setpoint(self.setpoint, envelope)

    def message(self, mav: Any, time_boot_ms: int, target_system: int,
                target_component: int) -> Any:
        psp = self.setpoint
        p_px4 = tuple(a + b for a, b in zip(psp.p_ned, self.offset, strict=True))
        return mav.set_position_target_local_ned_encode(
            time_boot_ms & 0xFFFFFFFF, target_system, target_component, MAV_FRAME_LOCAL_NED,
            POSITION_MASK_YAW_RATE_IGNORE, *p_px4, *psp.v_ned, *psp.a_ned, psp.yaw_rad, 0.0)

    @staticmethod
    def longest_message(mav: Any) -> Any:
        """As :meth:`AttitudeCommand.longest_message`."""
        return mav.set_position_target_local_ned_encode(1, 1, 1, 1, 7, *([1.0] * 11))

    def columns(self) -> dict[str, Any]:
        """PX4 flies its own cascade: log its attitude target as it reports it."""
        row: dict[str, Any] = {k: math.nan for k in SETPOINT_COLUMNS}
        row["saturated"] = False
        row["hover_thrust_norm"] = self.hover_thrust_norm
        tgt = self.target
        if tgt is not None:
            q = tgt.q_ned_frd
            r, pch, y = quat_to_euler(q)
            row.update({"q_sp_w": q[0], "q_sp_x": q[1], "q_sp_y": q[2], "q_sp_z": q[3],
                        "roll_sp_rad": r, "pitch_sp_rad": pch, "yaw_sp_rad": y,
                        "thrust_sp_norm": tgt.thrust_norm,
                        "thrust_sp_n": tgt.thrust_norm / self.hover_thrust_norm
                        * self.weight_n})
        return row


class Controller(Protocol):
    """A controller of the setpoint stream."""

    @property
    def name(self) -> str: ...

    @property
    def follows_descent_on_ground(self) -> bool:
        """After touchdown the descent reference goes on (PX4 presses onto the ground
        itself) rather than a ground idle at the touchdown point."""

    def command(self, u: ControlInput) -> Command:
        """The setpoint for one sample."""

    def reset_integral(self) -> None:
        """Takeoff: the integral starts from zero."""


class IbsmcControl:
    """The IB-SMC (``law``: the controller, or the gain design's identifying wrapper)."""

    name = "ibsmc"
    follows_descent_on_ground = False
    #: the tracker slows the reference down when the command saturates or the vehicle
    #: falls behind (ibsmc_offboard.trajectory.pacing)
    paces_reference = True

    def __init__(self, law: IbsmcOffboardController) -> None:
        self.law = law

    def command(self, u: ControlInput) -> AttitudeCommand:
        if u.idle:
            return AttitudeCommand(self.law.idle(u.idle_yaw))
        att = u.attitude
        p: Sequence[float] = u.position.p_ned
        return AttitudeCommand(self.law.update(
            u.ref, p, u.position.v_ned, quat_to_matrix(att.q_ned_frd),
            tilt_of_quat(att.q_ned_frd), u.dt, integrate=u.integrate and u.airborne,
            airborne=u.airborne, tilt_max_rad=u.tilt_land_rad if u.low else None,
            freeze_xy=u.low, yaw_rate_rad_s=float(att.omega_frd[2])))

    def reset_integral(self) -> None:
        self.law.reset_integral()


class Px4PassThrough:
    """PX4's own position controller flies the reference (``--controller px4``)."""

    name = "px4"
    follows_descent_on_ground = True
    #: PX4's own position controller does not slow its setpoints (it falls behind)
    paces_reference = False

    def __init__(self, hover_thrust_norm: float, weight_n: float) -> None:
        self.hover_thrust_norm = hover_thrust_norm
        self.weight_n = weight_n

    def command(self, u: ControlInput) -> PositionCommand:
        if u.idle:
            psp = PositionSetpoint(u.idle_p, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), u.idle_yaw)
        else:
            psp = position_setpoint(u.ref)
        return PositionCommand(psp, u.offset, u.attitude_target, self.hover_thrust_norm,
                               self.weight_n)

    def reset_integral(self) -> None:
        pass


# ------------------------------------------------------------------ the registry


@dataclass(frozen=True)
class LawInputs:
    """What a law is built from, at the plan (:mod:`.preflight`): the vehicle, the gains
    file, the envelope the mission and PX4's parameters allow, the hover thrust, and (a
    law that ``designs_gains``, ``--gains auto``) the gain design's wrapper of its core."""

    airframe: Airframe
    gains: Gains
    envelope: Envelope
    hover_thrust_norm: float
    estimate_hover: bool = True
    identify: Callable[[Any], Any] | None = None


@dataclass(frozen=True)
class ControllerKind:
    """A controller law as the flight knows it: what it must know before the law exists
    (streams, the uplink budget, the gain design) and how to build it."""

    name: str
    #: its name in the report's figures and tables
    label: str
    #: the law, built at the plan; None: PX4 flies the mission itself (``runs_mission``)
    build: Callable[[LawInputs], Controller] | None = None
    #: PX4 flies the mission itself (no setpoint stream, :mod:`.mission_mode`)
    runs_mission: bool = False
    #: ATTITUDE_TARGET's stream rate the controller needs (Hz; None: off unless the gain
    #: design needs it)
    attitude_target_hz: float | None = None
    #: the command it streams (its longest message is the uplink budget's unit)
    setpoint: type[AttitudeCommand] | type[PositionCommand] = PositionCommand
    #: it runs its own position loop, whose gains ``--gains auto`` designs
    designs_gains: bool = False


#: The registry: every controller a flight can be flown with, by name (:func:`register`).
CONTROLLERS: dict[str, ControllerKind] = {}


def register(kind: ControllerKind) -> ControllerKind:
    """Add a law to :data:`CONTROLLERS` (a name taken twice is a mistake)."""
    if kind.name in CONTROLLERS:
        raise ValueError(f"controller {kind.name!r} is registered already")
    if (kind.build is None) != kind.runs_mission:
        raise ValueError(f"controller {kind.name!r}: a law streams setpoints (build) or "
                         "PX4 flies the mission (runs_mission), one of the two")
    CONTROLLERS[kind.name] = kind
    return kind


def controller_names() -> str:
    """The registered names, for a message: ``ibsmc, px4 or px4-mission``."""
    names = list(CONTROLLERS)
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


def longest_setpoint_message(mav: Any, kind: ControllerKind) -> Any:
    """The controller's setpoint message at its longest: the uplink budget's unit."""
    return kind.setpoint.longest_message(mav)


def _build_ibsmc(u: LawInputs) -> Controller:
    law = IbsmcOffboardController(u.gains.translational, u.airframe, u.envelope,
                                  u.hover_thrust_norm, estimate_hover=u.estimate_hover)
    if u.identify is not None:
        law = cast(IbsmcOffboardController, u.identify(law))
    return IbsmcControl(law)


def _build_px4(u: LawInputs) -> Controller:
    return Px4PassThrough(u.hover_thrust_norm, u.airframe.weight_n)


register(ControllerKind("ibsmc", "IB-SMC", _build_ibsmc, setpoint=AttitudeCommand,
                        designs_gains=True))
register(ControllerKind("px4", "PX4 P-PID", _build_px4, attitude_target_hz=10.0))
register(ControllerKind("px4-mission", "PX4 mission", runs_mission=True))
