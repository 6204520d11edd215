"""The COMMAND_LONG client (``ibsmc_offboard.mavlink.commands``): futures, retries at their
deadlines, gated retries, withdrawal, and the errors :meth:`CommandClient.call` raises.

Sans-socket: the client's ``send`` is a list, time is passed in, ACKs are pymavlink
COMMAND_ACK messages built here; the event loop only completes the futures."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from ibsmc_offboard.errors import CommandRejected, LinkTimeout
from ibsmc_offboard.mavlink.command_tracker import CommandRequest
from ibsmc_offboard.mavlink.commands import CommandClient, command_long
from ibsmc_offboard.mavlink.px4 import MavCmd, MavResult

VEHICLE, AUTOPILOT, OWN = 1, 1, 1
ARM = int(MavCmd.COMPONENT_ARM_DISARM)
MODE = int(MavCmd.DO_SET_MODE)


class _Ids:
    def __init__(self) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=VEHICLE, srcComponent=AUTOPILOT)


def _ack(command: int, result: int, *, progress: int = 0, target: int = OWN) -> Any:
    """A COMMAND_ACK as the vehicle sends it (its ids as the source), decoded."""
    ids = _Ids()
    msg = ids.mav.command_ack_encode(command, result, progress, 0, target, 191)
    buf = msg.pack(ids.mav)
    return mavlink2.MAVLink(None).parse_char(bytearray(buf))


def _client(timeout_s: float = 0.5,
            retries: int = 2) -> tuple[CommandClient, list[CommandRequest]]:
    sent: list[CommandRequest] = []
    return CommandClient(sent.append, timeout_s=timeout_s, retries=retries,
                         own_system=OWN), sent


def test_an_ack_completes_the_future_and_nothing_is_resent() -> None:
    async def main() -> None:
        cc, sent = _client()
        fut = cc.submit(ARM, (1.0,), VEHICLE, AUTOPILOT, now=0.0)
        assert [r.command for r in sent] == [ARM] and not fut.done()
        assert cc.pending((ARM, VEHICLE, AUTOPILOT)) and cc.next_deadline() == 0.5
        cc.on_ack(_ack(ARM, MavResult.ACCEPTED), 0.1)
        await asyncio.sleep(0)
        out = fut.result()
        assert out.accepted and out.attempts == 1
        cc.poll(5.0)
        assert len(sent) == 1 and cc.next_deadline() is None
    asyncio.run(main())


def test_retries_at_their_deadlines_then_a_time_out() -> None:
    async def main() -> None:
        cc, sent = _client(timeout_s=0.5, retries=2)
        fut = cc.submit(ARM, (1.0,), VEHICLE, AUTOPILOT, now=0.0)
        cc.poll(0.4)
        assert len(sent) == 1                          # not yet due
        cc.poll(0.5)
        assert len(sent) == 2 and sent[1].confirmation == 1   # MAVLink's confirmation count
        cc.poll(1.0)
        assert len(sent) == 3 and sent[2].confirmation == 2
        cc.poll(1.5)                                   # no retry left: timed out
        assert len(sent) == 3
        await asyncio.sleep(0)
        out = fut.result()
        assert out.timed_out and out.attempts == 3
    asyncio.run(main())


def test_in_progress_extends_the_wait_and_sends_no_retry() -> None:
    async def main() -> None:
        cc, sent = _client(timeout_s=0.5, retries=2)
        fut = cc.submit(ARM, (1.0,), VEHICLE, AUTOPILOT, now=0.0)
        cc.on_ack(_ack(ARM, MavResult.IN_PROGRESS, progress=40), 0.2)
        cc.poll(1.0)
        await asyncio.sleep(0)
        assert len(sent) == 1 and not fut.done()       # in progress: no resend
        cc.on_ack(_ack(ARM, MavResult.ACCEPTED), 1.5)
        await asyncio.sleep(0)
        assert fut.result().accepted
    asyncio.run(main())


def test_a_gated_retry_waits_for_its_gate() -> None:
    async def main() -> None:
        cc, sent = _client(timeout_s=0.5, retries=4)
        key = (MODE, VEHICLE, AUTOPILOT)
        wanted = {"yes": False}
        seen: list[float] = []

        def allow(last_sent: float) -> bool:
            seen.append(last_sent)
            return wanted["yes"]
        cc.gate(key, allow, 0.0)
        fut = cc.submit(MODE, (1.0, 4.0, 3.0), VEHICLE, AUTOPILOT, now=0.0)
        cc.poll(0.5)
        assert len(sent) == 1 and seen == [0.0]        # held back: the gate said no
        wanted["yes"] = True
        cc.poll(1.0)
        assert len(sent) == 2 and seen[-1] == 0.0
        wanted["yes"] = False
        cc.poll(1.5)
        assert len(sent) == 2 and seen[-1] == 1.0      # the gate is told the last send
        cc.ungate(key)
        cc.poll(2.0)
        assert len(sent) == 3                          # ungated: retried as any command
        # a retry held back still used its turn: 5 attempts due (0, 0.5, 1, 1.5, 2 s), 3 sent
        assert sent[-1].confirmation == 4
        cc.poll(2.5)
        await asyncio.sleep(0)
        assert fut.result().timed_out and len(sent) == 3
    asyncio.run(main())


def test_withdraw_cancels_the_future_and_sends_nothing_more() -> None:
    async def main() -> None:
        cc, sent = _client()
        a = cc.submit(MODE, (1.0, 4.0, 3.0), VEHICLE, AUTOPILOT, now=0.0)
        b = cc.submit(ARM, (1.0,), VEHICLE, AUTOPILOT, now=0.0)
        cc.withdraw((MODE, VEHICLE, AUTOPILOT))
        assert a.cancelled() and not b.done()
        cc.poll(0.5)
        assert [r.command for r in sent] == [MODE, ARM, ARM]
        cc.on_ack(_ack(MODE, MavResult.ACCEPTED), 0.6)      # a late ACK of the withdrawn one
        cc.withdraw_all()
        assert b.cancelled()
        cc.poll(5.0)
        assert len(sent) == 3
    asyncio.run(main())


def test_a_second_command_of_a_kind_replaces_the_first() -> None:
    async def main() -> None:
        cc, sent = _client()
        first = cc.submit(MODE, (1.0, 4.0, 3.0), VEHICLE, AUTOPILOT, now=0.0)
        second = cc.submit(MODE, (1.0, 4.0, 4.0), VEHICLE, AUTOPILOT, now=0.1)
        assert first.cancelled() and not second.done()
        cc.on_ack(_ack(MODE, MavResult.ACCEPTED), 0.2)
        await asyncio.sleep(0)
        assert second.result().accepted
    asyncio.run(main())


def test_an_ack_for_another_system_is_not_ours() -> None:
    async def main() -> None:
        cc, sent = _client()
        fut = cc.submit(ARM, (1.0,), VEHICLE, AUTOPILOT, now=0.0)
        cc.on_ack(_ack(ARM, MavResult.ACCEPTED, target=OWN + 1), 0.1)
        await asyncio.sleep(0)
        assert not fut.done() and cc.tracker.unmatched_acks == 1
    asyncio.run(main())


def test_call_names_the_command_in_its_errors() -> None:
    async def refused() -> None:
        cc, _ = _client()
        loop = asyncio.get_running_loop()
        loop.call_soon(cc.on_ack, _ack(ARM, MavResult.TEMPORARILY_REJECTED), 0.1)

        async def reason() -> str:
            return "No offboard signal"
        await cc.call(ARM, (1.0,), VEHICLE, AUTOPILOT, "arm", 0.0, reason=reason)

    with pytest.raises(CommandRejected) as err:
        asyncio.run(refused())
    text = str(err.value)
    assert text.startswith("arm: MAV_CMD_COMPONENT_ARM_DISARM (400)"), text
    assert "TEMPORARILY_REJECTED" in text and "No offboard signal" in text

    async def silent() -> None:
        cc, _ = _client(timeout_s=0.5, retries=1)
        loop = asyncio.get_running_loop()
        loop.call_soon(cc.poll, 0.5)
        loop.call_later(0.01, cc.poll, 1.0)
        await cc.call(ARM, (1.0,), VEHICLE, AUTOPILOT, "arm", 0.0)

    with pytest.raises(LinkTimeout, match="arm: no COMMAND_ACK for .* after 2 attempts"):
        asyncio.run(silent())


def test_command_long_carries_every_field() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=OWN, srcComponent=191)
    req = CommandRequest(MODE, VEHICLE, AUTOPILOT, (1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 7.5),
                         confirmation=2)
    msg = command_long(mav, req)
    assert (msg.target_system, msg.target_component, msg.command, msg.confirmation) == \
        (VEHICLE, AUTOPILOT, MODE, 2)
    assert (msg.param1, msg.param2, msg.param3, msg.param7) == (1.0, 4.0, 3.0, 7.5)
