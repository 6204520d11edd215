"""A mission the airframe cannot fly with its margin is refused before arming (issue 22):
``ibsmc-fly --dry-run`` from the airframe file, and a flight against the mock from the
hover thrust the vehicle says (MPC_THR_HOVER): one line naming the file, the key and the
segment, with the speed it can fly; exit 2 as for any bad mission; the mock never armed."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from flight_rig import finish, mock, start_fly, truth_modes

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "unit"))
from test_feasibility import fast_stadium  # noqa: E402

from ibsmc_offboard.cli.fly import main  # noqa: E402
from ibsmc_offboard.failsafe import EXIT_ABORTED  # noqa: E402

pytestmark = pytest.mark.e2e
STADIUM = ROOT / "missions" / "stadium.yaml"
ORIGIN = "24.968305555555556,121.19033333333333,30"


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert "Traceback" not in err and len(lines) == 1, err
    return lines[0]


def test_dry_run_refuses_a_mission_too_fast_for_the_airframe(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fast = fast_stadium(tmp_path)
    assert main([str(fast), "--dry-run", "--origin", ORIGIN]) == 2
    line = _one_line(capsys.readouterr().err)
    assert line.startswith(f"ibsmc-fly: error: {fast}:") and "takeoff.climb_speed_m_s" in line
    assert "segment takeoff to P1" in line and "times slower: speed_m_s <=" in line, line
    assert main([str(STADIUM), "--dry-run", "--origin", ORIGIN]) == 0
    assert '"peak_rotor_utilisation"' in capsys.readouterr().out


def test_a_vehicle_that_says_it_hovers_at_75_percent_is_not_armed(tmp_path: Path) -> None:
    """The mock says MPC_THR_HOVER 0.75 (a heavy vehicle): the stadium's takeoff then
    needs more than 80 % of its rotors; ibsmc-fly refuses after reading the parameter,
    before OFFBOARD or arming, and says how much slower it could fly."""
    with mock(0, tmp_path, speed=0.0, extra=["--param", "MPC_THR_HOVER=0.75"]) as sim:
        code, _, err = finish(start_fly(STADIUM, sim.client_port, tmp_path))
    assert code == 2, err
    line = [ln for ln in err.splitlines() if "segment" in ln]
    assert len(line) == 1 and "Traceback" not in err, err
    assert "MPC_THR_HOVER 0.750" in line[0] and "times slower" in line[0], line
    modes = truth_modes(tmp_path, 0)
    assert modes and all(armed == 0 for _, _, armed in modes), modes[-3:]
    assert all(mode != "OFFBOARD" for _, mode, _ in modes)


def test_a_horizontal_margin_above_the_thrust_limit_is_refused_before_arming(
        tmp_path: Path) -> None:
    """MPC_THR_XY_MARG (the thrust the IB-SMC keeps for the horizontal when the vertical
    takes it, as PX4's PositionControl::_velocityControl does) above MPC_THR_MAX cannot be
    kept: one line naming both parameters, and the vehicle is never armed."""
    params = ["--param", "MPC_THR_HOVER=0.3", "--param", "MPC_THR_MAX=0.35",
              "--param", "MPC_THR_XY_MARG=0.5"]
    with mock(0, tmp_path, speed=0.0, extra=params) as sim:
        code, _, err = finish(start_fly(STADIUM, sim.client_port, tmp_path))
    assert code == EXIT_ABORTED and "Traceback" not in err, (code, err)
    line = [ln for ln in err.splitlines() if "MPC_THR_XY_MARG" in ln]
    assert len(line) == 1, err
    assert "MPC_THR_XY_MARG 0.5 outside [0, MPC_THR_MAX 0.35]" in line[0], line
    modes = truth_modes(tmp_path, 0)
    assert modes and all(armed == 0 for _, _, armed in modes), modes[-3:]
