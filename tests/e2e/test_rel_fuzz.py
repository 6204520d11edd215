"""Fuzzing during a flight (docs/reliability.md A1-A5): every corpus of ``fuzz_corpora`` thrown at
the mock's offboard and GCS ports while ``ibsmc-fly`` flies a hover against it.

Pass: the mock keeps flying and answering (0 handler errors, 0 decode errors), not one
fuzzed frame is acted on (the mock counts what each sender's messages made it do), the
flight lands and disarms normally (exit 0). Mock instance 33; the bench
(``python -m bench.fuzz``) runs the same with 10,000 frames per corpus.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import pytest
from _reactions import observe
from _relrig import LOCAL, fly_hover, rel_mock, send_datagrams
from flight_rig import finish
from fuzz_corpora import CORPORA, corpus

from ibsmc_offboard.flight import FlightConfig
from ibsmc_offboard.mavlink.codec import MavCodec

pytestmark = pytest.mark.e2e

N_PER_CORPUS = 400


def _acted(status: dict[str, Any], sysid: int) -> dict[str, int]:
    by = dict(status["acted"].get(str(sysid), {}))
    by.pop("forwarded", None)       # routing between links (PX4 -f), not an action
    return by


def test_the_client_corpora_address_acks_to_ibsmc_flys_own_ids() -> None:
    """A fuzzed COMMAND_ACK toward the client is addressed to the ids ibsmc-fly sends as
    (onboard identity: the vehicle's system id, the onboard computer), so it is refused
    for what it carries, not passed by as another system's; the ``wrong_target`` acks
    are another client's."""
    own = FlightConfig(mission=Path("m.yaml")).own_ids(35)[:2]
    check = MavCodec(35, 1)
    targets: dict[str, set[tuple[int, int]]] = {}
    for name in ("poison", "wrong_target"):
        for data in corpus(name, 300, vehicle_sysid=35, toward="client", seed=3):
            for msg in check.decode(data, datagram=True):
                if msg.get_type() == "COMMAND_ACK":
                    targets.setdefault(name, set()).add(
                        (msg.target_system, msg.target_component))
    assert targets["poison"] == {own}
    assert own not in targets["wrong_target"]


def test_fuzzing_the_mock_ports_during_a_flight_acts_on_nothing(tmp_path: Path) -> None:
    corpora = [corpus(name, N_PER_CORPUS, vehicle_sysid=34, seed=11, fuzz_sysid=60 + i)
               for i, name in enumerate(CORPORA)]
    # 6x: a loaded machine's scheduling hiccups are seconds of vehicle time at 10x
    with rel_mock(tmp_path, 33, 6.0, "--seed", "5", gcs=True) as mock:
        assert mock.sysid == 34
        fly = fly_hover(tmp_path, mock.client_port, hold_s=12.0)
        mock.ctl.wait(lambda s: s["mode"] == "OFFBOARD" and s["armed"] and not s["landed"],
                      timeout_s=30, what="the flight to be airborne in OFFBOARD")
        before = mock.ctl.status()
        sent: dict[str, int] = {}
        assert mock.gcs_port is not None
        targets = [(LOCAL, mock.offboard_port), (LOCAL, mock.gcs_port)]

        def run() -> None:
            for name, frames in zip(CORPORA, corpora, strict=True):
                sent[name] = send_datagrams(frames, targets, rate_hz=2000.0)

        th = threading.Thread(target=run, daemon=True)
        th.start()
        th.join(30)
        assert not th.is_alive()
        during = mock.ctl.status()
        rc, out, err = finish(fly, 90)
        after = mock.ctl.status()
    assert rc == 0, err[-3000:]
    assert "landed and disarmed" in out
    for i, name in enumerate(CORPORA):
        assert sent[name] == 2 * N_PER_CORPUS, name
        assert _acted(after, 60 + i) == {}, (name, after["acted"])
    # nothing but ibsmc-fly (the vehicle's onboard controller: its system id) made the
    # vehicle do anything; passing a frame on between links (PX4 -f) is not an action
    acting = {k for k, v in after["acted"].items() if set(v) - {"forwarded"}}
    assert acting - {str(mock.sysid)} <= {str(60 + i) for i in range(len(CORPORA))}, \
        after["acted"]
    assert after["stats"]["handler_errors"] == 0
    links = after["links"]
    assert links["offboard"]["decode_errors"] == 0 and links["gcs"]["decode_errors"] == 0
    # the corrupted frames were seen and dropped; the poison setpoints were refused
    bad = sum(links[k]["codec"]["bad_data"] for k in ("offboard", "gcs"))
    assert bad >= 3 * N_PER_CORPUS
    assert after["stats"]["rejected_setpoints"] - before["stats"]["rejected_setpoints"] \
        >= N_PER_CORPUS // 4
    assert during["mode"] == "OFFBOARD" and during["armed"]
    assert not any(e["failsafe"] for e in after["nav_events"])
    refused = after["stats"]["rejected_setpoints"] - before["stats"]["rejected_setpoints"]
    observe("fuzz_mock", f"{sum(sent.values()):,} datagrams (2 ports): 0 acted on, 0 "
                         f"handler or decode errors, {refused} setpoints refused, no "
                         f"failsafe; the flight landed (exit {rc})")
