"""The fleet bench's verdict (bench/bench_fleet.py): pure, on made-up run figures."""

from __future__ import annotations

import math
from typing import Any

from bench.bench_fleet import FARM_RTF_MIN, farm_rtf, verdict


def _run(n: int = 10, *, landed: int = 10, rtf: float = 1.0, p99: float = 1.0,
         gave_way: int = 0) -> dict[str, Any]:
    return {"n": n, "landed": landed, "exit_code": 0 if landed == n else 5,
            "vehicles": [{"exit_code": 0, "reason": "landed and disarmed"}] * landed
            + [{"exit_code": 5, "reason": "tracking error: Hold"}] * (n - landed),
            "rates_hz": [50.0] * landed, "latency": {"p99_ms": p99},
            "farm": {"rtf": [1.0] * (n - 1) + [rtf], "gave_way": [gave_way] + [0] * (n - 1)}}


def test_a_fleet_that_lands_on_a_real_time_farm_passes() -> None:
    assert verdict(_run()) == (True, True, "")
    assert verdict(_run(p99=6.0)) == (True, False, "p99 6.00 ms")


def test_a_slow_farm_is_reported_as_the_limit_not_as_slips() -> None:
    """The honest clock slows a farm that cannot hold real time: the vehicles land, and
    the run names the farm's achieved real-time factor as the limit."""
    holds, passes, why = verdict(_run(rtf=0.8, gave_way=12))
    assert not holds and not passes
    assert "real-time factor of 0.80" in why and "12 times" in why and "the farm" in why
    assert verdict(_run(rtf=FARM_RTF_MIN))[1]
    assert math.isnan(farm_rtf({"farm": {}}))
    assert not verdict({**_run(), "farm": {}})[1]        # farm figures lost: not a pass


def test_vehicles_that_did_not_land_come_first_with_their_reasons() -> None:
    holds, passes, why = verdict(_run(landed=7, rtf=0.8))
    assert not holds and "3 vehicles did not land (exit 5: 3 x tracking error)" in why
