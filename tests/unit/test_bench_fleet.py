"""The fleet bench's verdict (bench/bench_fleet.py): pure, on made-up run figures."""

from __future__ import annotations

import math
from typing import Any

from bench.bench_fleet import (
    FARM_RTF_MIN,
    FLY_CORE,
    SIM_CORE,
    farm_rtf,
    farm_split,
    merge_farms,
    verdict,
)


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


def test_a_farm_split_over_two_processes_flies_every_mock_once_one_per_core() -> None:
    for n in (1, 2, 25, 30):
        split = farm_split(n, 2)
        idx = [i for first, k, _ in split for i in range(first, first + k)]
        assert idx == list(range(n))
        assert [core for *_, core in split] == [SIM_CORE, FLY_CORE][:len(split)]
    assert farm_split(25, 2) == [(0, 13, SIM_CORE), (13, 12, FLY_CORE)]
    assert farm_split(25, 1) == [(0, 25, SIM_CORE)]


def test_the_slowest_mock_of_either_farm_decides() -> None:
    """A split farm is judged as one: the slow half names the farm as the limit."""
    farm = merge_farms([{"rtf": [1.0, 1.0], "gave_way": [0, 0], "cpu_share": 0.5},
                        {"rtf": [0.9], "gave_way": [3], "cpu_share": 0.25}])
    assert farm["rtf"] == [1.0, 1.0, 0.9] and farm["gave_way"] == [0, 0, 3]
    assert farm["cpu_share"] == 0.75 and farm["cpu_shares"] == [0.5, 0.25]
    holds, passes, why = verdict({**_run(3, landed=3), "farm": farm})
    assert not passes and "real-time factor of 0.90" in why and "3 times" in why
    assert merge_farms([]) == {}


def test_hold_reaches_the_fleets_flights(monkeypatch: Any) -> None:
    """``bench_fleet run --hold S`` flies each vehicle's hover for S s (it was accepted
    and ignored: every fleet held 10 s)."""
    import numpy as np

    from bench import bench_fleet

    holds: list[float] = []
    seen: dict[str, Any] = {}

    def fake_fly(n: int, *, hold_s: float, **kw: Any) -> Any:
        holds.append(hold_s)
        raise RuntimeError("not flown here")

    monkeypatch.setattr(bench_fleet, "fly_fleet", fake_fly)
    monkeypatch.setattr(bench_fleet, "client_alone", lambda *a: {})
    monkeypatch.setattr(bench_fleet, "echo_floor", lambda s: np.array([0.1]))
    monkeypatch.setattr(bench_fleet.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(bench_fleet.os, "sched_setaffinity", lambda *a: None, raising=False)
    bench_fleet.run(sizes=[2], hold_s=3.5)
    bench_fleet.run(sizes=[2], quick=True)
    assert holds == [3.5, 5.0]
    real_run = bench_fleet.run
    monkeypatch.setattr(bench_fleet, "run",
                        lambda **kw: seen.update(kw) or real_run(**kw))
    assert bench_fleet.main(["run", "--sizes", "2", "--hold", "2.5"]) == 0
    assert seen["hold_s"] == 2.5 and holds[-1] == 2.5
