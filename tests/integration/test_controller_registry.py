"""A new controller law is its class and one registry entry (issue 25, point 4).

The example law below, :class:`PositionOnly`, is the whole of what adding a law takes: a
:class:`~ibsmc_offboard.flight.controllers.Controller` and one
:func:`~ibsmc_offboard.flight.controllers.register` call (here scoped to the test). It
flies the reference's position alone (no velocity or acceleration feed-forward) through
PX4's own position loop. The tests show that nothing else has to know of it: the command
line offers it, the configuration and the uplink budget accept it, the report labels it,
the tracker's step flies it, and a lockstep flight against the mock (a real process, real
MAVLink) takes off, hovers and lands with it, its name in every row of the log.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Iterator
from pathlib import Path

import pytest
from _mockproc import mock_process

from ibsmc_offboard.cli.fly import build_parser
from ibsmc_offboard.failsafe import FailsafeConfig, Supervisor
from ibsmc_offboard.flight import FlightConfig, fly, uplink_bytes_per_s
from ibsmc_offboard.flight.controllers import (
    CONTROLLERS,
    ControlInput,
    ControllerKind,
    LawInputs,
    PositionCommand,
    register,
)
from ibsmc_offboard.flight.tracker import Phase, Sample, Tracker
from ibsmc_offboard.flightcontrol import Envelope, PositionSetpoint
from ibsmc_offboard.flightlog import read_flight_log
from ibsmc_offboard.frames import euler_to_quat
from ibsmc_offboard.params import CONFIG_DIR, load_airframe, load_gains
from ibsmc_offboard.report import controller_label
from ibsmc_offboard.trajectory import HoldReference
from ibsmc_offboard.vehicle import AttitudeSample, PositionSample

ROOT = Path(__file__).resolve().parents[2]
NAME = "example-position-only"


class PositionOnly:
    """The example law: the reference's position as SET_POSITION_TARGET_LOCAL_NED, with
    zero velocity and acceleration; PX4's position loop flies it."""

    name = NAME
    follows_descent_on_ground = True

    def __init__(self, u: LawInputs) -> None:
        self.hover_thrust_norm = u.hover_thrust_norm
        self.weight_n = u.airframe.weight_n

    def command(self, u: ControlInput) -> PositionCommand:
        p = u.idle_p if u.idle else tuple(float(c) for c in u.ref.p)
        yaw = u.idle_yaw if u.idle else float(u.ref.yaw)
        psp = PositionSetpoint((p[0], p[1], p[2]), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw)
        return PositionCommand(psp, u.offset, u.attitude_target, self.hover_thrust_norm,
                               self.weight_n)

    def reset_integral(self) -> None:
        pass


@pytest.fixture
def example_law() -> Iterator[ControllerKind]:
    """The one registry entry, for this test only."""
    kind = register(ControllerKind(NAME, "position only", PositionOnly))
    try:
        yield kind
    finally:
        del CONTROLLERS[NAME]


def test_the_registry_refuses_a_name_twice_and_a_law_without_a_build() -> None:
    with pytest.raises(ValueError, match="registered already"):
        register(ControllerKind("ibsmc", "again", CONTROLLERS["ibsmc"].build))
    with pytest.raises(ValueError, match="one of the two"):
        register(ControllerKind("nothing", "no law"))
    assert "nothing" not in CONTROLLERS


def test_everything_that_names_a_law_reads_the_registry(example_law: ControllerKind
                                                        ) -> None:
    args = build_parser().parse_args(["missions/hover.yaml", "--controller", NAME])
    assert args.controller == NAME
    cfg = FlightConfig(mission=ROOT / "missions/hover.yaml", controller=NAME)
    assert cfg.controller == NAME
    # its command is PX4's position target: the same uplink as the P-PID pass-through
    assert uplink_bytes_per_s(50.0, NAME, False) == uplink_bytes_per_s(50.0, "px4", False)
    assert uplink_bytes_per_s(50.0, NAME, False) != uplink_bytes_per_s(50.0, "ibsmc", False)
    assert controller_label(NAME) == "position only"
    del CONTROLLERS[NAME]
    with pytest.raises(ValueError, match=f"unknown controller '{NAME}'"):
        FlightConfig(mission=ROOT / "missions/hover.yaml", controller=NAME)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["missions/hover.yaml", "--controller", NAME])
    CONTROLLERS[NAME] = example_law


def test_the_tracker_flies_the_registered_law(example_law: ControllerKind) -> None:
    """Built from its entry as the preflight builds it, stepped by the tracker's step."""
    af = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    gains = load_gains(CONFIG_DIR / "gains_flight.yaml")
    assert example_law.build is not None
    law = example_law.build(LawInputs(af, gains, Envelope(), af.hover_thrust_norm))
    tr = Tracker(Supervisor(FailsafeConfig()), rate_hz=50.0, controller_name=NAME)
    start = PositionSample(0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0,
                           "LOCAL_POSITION_NED", 0)
    climb = HoldReference(0.0, (1.0, 2.0, -3.0), yaw=0.5, phase="hold")

    class Still:
        duration_s = 5.0

        def sample(self, t: float) -> HoldReference:
            return HoldReference(t, climb.p, yaw=0.5, phase="hold")

    tr.plan(Still(), start, 0.0, [], [], envelope=Envelope(), controller=law,  # type: ignore[arg-type]
            descent_speed_m_s=0.5, hover_thrust_norm=af.hover_thrust_norm)
    tr.start_stream(0.0)
    tr.take_off(0.0)
    att = AttitudeSample(0.0, euler_to_quat(0.0, 0.0, 0.0), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0),
                         0.0)
    t = 0.1
    step = tr.step(Sample(PositionSample(t, (0.0, 0.0, -0.5), (0.0, 0.0, -1.0), t,
                                         "LOCAL_POSITION_NED", 0), att))
    assert tr.phase == Phase.TRAJECTORY
    assert isinstance(step.command, PositionCommand)
    sp = step.command.setpoint
    assert sp.p_ned == (1.0, 2.0, -3.0) and sp.v_ned == (0.0, 0.0, 0.0)
    assert sp.a_ned == (0.0, 0.0, 0.0) and math.isclose(sp.yaw_rad, 0.5)
    assert step.row is not None and step.row["controller"] == NAME


@pytest.mark.e2e
def test_a_lockstep_flight_with_the_registered_law(example_law: ControllerKind,
                                                   tmp_path: Path) -> None:
    """The same path that flies ``ibsmc`` and ``px4``: ``fly`` in this process, the mock a
    real process in lockstep; the hover mission flown and landed."""
    log_path = tmp_path / "flight.csv"
    with mock_process(tmp_path, 41, 0.0, lockstep=True) as mock:
        cfg = FlightConfig(mission=ROOT / "missions/hover.yaml",
                           connect=f"udp://:{mock.client_port}", controller=NAME,
                           log_path=log_path, lockstep=True, handle_sigint=False)
        res = asyncio.run(fly(cfg, report=lambda text: None))
    assert res.exit_code == 0, res.reason
    log = read_flight_log(log_path)
    assert {r["controller"] for r in log.rows} == {NAME}
    phases = [r["phase"] for r in log.rows]
    assert "hold" in phases and phases[-1] == "landed"
    hold = [r for r in log.rows if r["phase"] == "hold"]
    assert max(abs(float(r["down_m"]) - float(r["down_d_m"])) for r in hold) < 0.5
