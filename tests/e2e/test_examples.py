"""The README's library example runs and does what it says (the README stays true)."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_own_simulator_example_converges():
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "own_simulator.py")],
                         capture_output=True, text=True, timeout=60, check=True).stdout
    m = re.search(r"position error after 20 s \(m\): \[([^\]]+)\]", out)
    assert m, out
    errors = [float(x) for x in m.group(1).split()]
    assert len(errors) == 3 and max(abs(e) for e in errors) < 0.05
    thrust = float(re.search(r"thrust_norm = ([0-9.]+)", out).group(1))
    assert abs(thrust - 0.5) < 0.01         # at hover the thrust is MPC_THR_HOVER
