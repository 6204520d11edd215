"""The soak, short (docs/reliability.md C7; the long one is ``python -m bench.soak``): the paper's
square flown twice over by ``ibsmc-fly`` with the radio gains, in lockstep at up to 6x (so
a loaded machine's scheduling hiccups cannot become vehicle-time delay), both of the mock's
links at 5 % loss and 20-150 ms one way, a ground station sending a command every 0.5 s
on the GCS link meanwhile. Pass: landed and disarmed, no failsafe on either side, no false
estimator reset or telemetry gap, every command acknowledged within 5 retries, and no
memory growth beyond noise."""

from __future__ import annotations

from pathlib import Path

import pytest
from _relrig import soak

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]


def test_short_soak_over_a_lossy_slow_link(tmp_path: Path) -> None:
    r = soak(tmp_path, mission=ROOT / "missions" / "paper_square.yaml", laps=2, speed=6.0,
             instance=37, gains=ROOT / "configs" / "gains_radio.yaml", lockstep=True)
    assert r["exit_code"] == 0, r["err"][-2000:]
    assert r["failsafes"] == []
    link = r["link"]
    assert link["estimate_resets"] == 0 and link["telemetry_implausible"] == 0
    assert "gap" not in r["err"] and "FAILSAFE" not in r["err"]
    p = r["pings"]
    assert p["sent"] >= 5 and p["acked"] == p["sent"], p
    assert r["summary"]["tracking"]["max_3d_m"] < 2.0
    # the loop delay the mock measured: the link's 2 x 20-150 ms and little more
    assert 0.1 < r["mock_stats"]["loop_delay_mean_s"] < 0.5
    rss = [v for _, v, _ in r["rss"] if v]
    assert len(rss) >= 4
    # after start-up the client's memory stays flat (bounded buffers, no rows kept)
    assert max(rss[2:]) - rss[2] < 8 * 1024, rss
