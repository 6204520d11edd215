"""The mission flight's upload strategy (:class:`~ibsmc_offboard.flight.mission_mode.
MissionUpload`) without a socket: each item request answered with its item, other
missions' and stray messages ignored, MISSION_ACK's type kept."""

from __future__ import annotations

from typing import Any

from ibsmc_offboard.flight.mission_mode import MissionItem, MissionUpload


class Msg:
    def __init__(self, kind: str, **fields: Any) -> None:
        self.kind = kind
        self.__dict__.update(fields)

    def get_type(self) -> str:
        return self.kind


def _items(n: int) -> list[MissionItem]:
    return [MissionItem(16, 5, (0.0, 0.5, 0.0, 0.0), 24.0, 121.0, 30.0 + k, "track", k)
            for k in range(n)]


def test_each_request_gets_its_item_and_the_ack_ends_it() -> None:
    up = MissionUpload(_items(3), lambda seq: ("item", seq))
    assert up.on_message(Msg("MISSION_REQUEST_INT", seq=0, mission_type=0)) == ("item", 0)
    assert up.on_message(Msg("MISSION_REQUEST", seq=2, mission_type=0)) == ("item", 2)
    assert up.on_message(Msg("MISSION_REQUEST_INT", seq=3, mission_type=0)) is None  # none
    assert up.on_message(Msg("MISSION_REQUEST_INT", seq=1, mission_type=1)) is None  # fence
    assert up.on_message(Msg("HEARTBEAT")) is None
    assert up.heard == 3 and up.ack is None
    assert up.on_message(Msg("MISSION_ACK", type=0, mission_type=0)) is None
    assert up.ack == 0 and up.heard == 4
    # once acknowledged, a late request is not answered
    assert up.on_message(Msg("MISSION_REQUEST_INT", seq=0, mission_type=0)) is None


def test_a_refusal_is_kept() -> None:
    up = MissionUpload(_items(1), lambda seq: seq)
    up.on_message(Msg("MISSION_ACK", type=13, mission_type=0))   # MAV_MISSION_NO_SPACE
    assert up.ack == 13
