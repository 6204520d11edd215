"""The loop bench's canned flight (bench/bench_loop.py) still flies the Flight it builds:
it reaches into the flight's tracker and link, so a refactor of either breaks it (the
fleet bench's client-alone rows and the loop row had both died on it, silently: a bench
section that raises becomes a 'not measured' row)."""

from __future__ import annotations

import asyncio
import time

from bench.bench_loop import _drain, make_flight


def test_the_canned_flight_answers_every_datagram_with_a_setpoint() -> None:
    n = 200
    f, link = make_flight(n, None)
    asyncio.run(_drain(f))
    assert f.setpoints_sent >= n - 1 and f.setpoints_refused == 0
    assert len(link.times) == n


def test_a_canned_flight_built_longer_ago_than_the_telemetry_timeout_still_flies() -> None:
    # What a loaded host does to the rig: seconds between building and reading. The first
    # estimate is fed again when the reading starts, as a live link's would be fresh.
    f, _ = make_flight(20, None)
    time.sleep(f.supervisor.config.telemetry_timeout_s + 0.25)
    asyncio.run(_drain(f))
    assert f.setpoints_sent >= 19 and f.supervisor.decision is None
