"""Property-based fuzzing of every input surface (tests/fuzz_surfaces.py,
tests/fuzz_links.py): a one-line error or a documented reaction, never a traceback, never
a setpoint from bad data, never a lost log. A few dozen examples each here (in process);
``python -m bench.fuzz --minutes 10`` runs the same properties for longer. Two real
processes close it: ibsmc-fly's dry run of a fuzzed mission, ibsmc-sim on fuzzed options.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from fuzz_surfaces import all_surfaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

SURFACES = {s.name: s for s in all_surfaces()}
#: examples per surface (the suite's share: a few seconds each)
EXAMPLES = {"frames_mock": 25, "ulog": 30, "mission": 40, "cli": 60}
BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parents[2]
SLOW = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much]


@pytest.mark.parametrize("name", sorted(SURFACES))
def test_surface_property(name: str) -> None:
    surface = SURFACES[name]

    @settings(max_examples=EXAMPLES.get(name, 50), deadline=None, database=None,
              suppress_health_check=SLOW)
    @given(surface.strategy)
    def prop(value: object) -> None:
        assert surface.check(value) in ("accepted", "refused")

    prop()


def test_every_surface_is_fuzzed() -> None:
    assert set(SURFACES) == {"mission", "gains", "airframe", "flight_log", "log_write",
                             "ulog", "key", "plan",
                             "url", "cli", "frames_client", "frames_mock", "envelope"}


@settings(max_examples=2, deadline=None, database=None, suppress_health_check=SLOW)
@given(SURFACES["mission"].strategy)
def test_ibsmc_fly_dry_run_of_a_fuzzed_mission_is_clean(text: str) -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "m.yaml"
        p.write_text(text, encoding="utf-8", errors="surrogatepass")
        r = subprocess.run([str(BIN / "ibsmc-fly"), str(p), "--dry-run", "--origin",
                            "24.97,121.19,30"], capture_output=True, text=True, timeout=60)
    assert "Traceback" not in r.stderr
    assert (r.returncode, r.stderr) == (0, "") or (
        r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1), r.stderr


@settings(max_examples=2, deadline=None, database=None, suppress_health_check=SLOW)
@given(st.lists(st.sampled_from(["--speed", "--physics-rate", "--control-rate", "--yaw",
                                 "--gust", "--truth-rate", "--gps-rate", "--home", "--wind",
                                 "--mass-scale"]), min_size=1, max_size=3),
       st.lists(st.sampled_from(["nan", "inf", "1e999", "-1", "0", "9" * 400, "1,2",
                                 "91,0,0", "2", "0.5"]), min_size=3, max_size=3))
def test_ibsmc_sim_on_fuzzed_options_is_clean(opts: list[str], values: list[str]) -> None:
    argv = [x for pair in zip(opts, values, strict=False) for x in pair]
    r = subprocess.run([str(BIN / "ibsmc-sim"), "--duration", "0.05", "--no-gcs",
                        "--offboard-port", "0", *argv], capture_output=True, text=True,
                       timeout=60, cwd=ROOT)
    assert "Traceback" not in r.stderr
    assert r.returncode in (0, 2), r.stderr
    if r.returncode == 2:
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
