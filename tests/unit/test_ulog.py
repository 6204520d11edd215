"""ULog out, no flights: the format's one encoder (``ibsmc_offboard.ulogformat``), the
client's flight log (``ibsmc_offboard.ulogwrite``) and the mock's ground truth
(``sitl_mock.truthulog``) written with it; every file is read back with pyulog (a
dependency of the project)."""

from __future__ import annotations

import csv
import io
import re
from pathlib import Path

import pytest
from pyulog import ULog

from ibsmc_offboard.flight.controllers import CONTROLLERS, ControllerKind
from ibsmc_offboard.ulogformat import MAGIC, ULogWriter
from ibsmc_offboard.ulogwrite import NAV_STATE, write_flight_ulog


def _read(data: bytes, tmp_path: Path, name: str = "x.ulg") -> ULog:
    (tmp_path / name).write_bytes(data)
    return ULog(str(tmp_path / name))


def _flight(controller: str) -> bytes:
    rows = [{"time_boot_ms": 1000 + 20 * k, "phase": ph, "controller": controller,
             "north_m": 0.1 * k, "east_m": 0.0, "down_m": -1.0}
            for k, ph in enumerate(["preflight", "takeoff", "track", "track", "failsafe"])]
    out = io.BytesIO()
    assert write_flight_ulog(out, rows, {"controller": controller}) == 5
    return out.getvalue()


def test_the_logged_mode_is_the_one_the_controller_registry_implies(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A flight flown by a controller that lets PX4 fly the mission (the registry's
    ``runs_mission``) is logged in AUTO.MISSION, any other in OFFBOARD; preflight and a
    failsafe the same for both. A law registered later counts as the shipped ones."""
    monkeypatch.setitem(CONTROLLERS, "test-mission",
                        ControllerKind("test-mission", "test", runs_mission=True))
    for controller, flying in (("ibsmc", "OFFBOARD"), ("px4", "OFFBOARD"),
                               ("px4-mission", "AUTO.MISSION"),
                               ("test-mission", "AUTO.MISSION"), ("unknown", "OFFBOARD")):
        ulog = _read(_flight(controller), tmp_path)
        st = next(d for d in ulog.data_list if d.name == "vehicle_status")
        # one status a phase: preflight, takeoff, track, failsafe
        assert list(st.data["nav_state"]) == [NAV_STATE["AUTO.LOITER"], NAV_STATE[flying],
                                              NAV_STATE[flying], NAV_STATE["AUTO.LOITER"]], \
            controller
        assert list(st.data["failsafe"]) == [0, 0, 0, 1]
        assert list(st.data["arming_state"]) == [1, 2, 2, 2]


# ------------------------------------------------------------------ the format's encoder


def test_every_message_the_encoder_writes_reads_back_with_pyulog(tmp_path: Path) -> None:
    """Header, flag bits, information (text, a number, text over one message as continued
    multi information), parameters, formats with arrays of every field type,
    subscriptions, data and logged text: pyulog reads each back as written."""
    out = io.BytesIO()
    w = ULogWriter(out, start_us=1_500_000)
    w.info("char", "sys_name", "test")
    w.info("int32_t", "ibsmc_n", -7)
    w.info("char", "long_text", "ab" * 40000)                  # 80 kB: two M messages
    w.param("MPC_XY_CRUISE", 5.0)
    w.param("COM_RC_IN_MODE", 1)
    fields = [("uint64_t", "timestamp"), ("int8_t", "a"), ("uint16_t", "b"), ("int16_t", "c"),
              ("uint32_t", "d"), ("int32_t", "e"), ("int64_t", "f"), ("double", "g"),
              ("bool", "h"), ("float[3]", "v"), ("uint8_t", "u")]
    w.topic("all_types", fields)
    w.topic("other", [("uint64_t", "timestamp"), ("float", "x")], multi_id=2)
    w.data("all_types", 2_000_000, -3, 60000, -20000, 4_000_000_000, -5, -(2 ** 40), 0.125,
           True, 1.0, 2.0, 3.0, 255)
    w.data("other", 2_000_100, 0.5)
    w.text(2_000_200, "hello", level=ord("4"))
    w.data("all_types", 2_000_300, 0, 0, 0, 0, 0, 0, 0.0, False, 0.0, 0.0, -1.0, 0)
    with pytest.raises(ValueError, match="before the first data"):
        w.topic("late", [("uint64_t", "timestamp")])
    data = out.getvalue()
    assert data[:16] == MAGIC + bytes([1]) + (1_500_000).to_bytes(8, "little")
    assert data[16:19] == (40).to_bytes(2, "little") + b"B"       # the flag bits first

    ulog = _read(data, tmp_path)
    assert ulog.start_timestamp == 1_500_000
    assert ulog.msg_info_dict["sys_name"] == "test" and ulog.msg_info_dict["ibsmc_n"] == -7
    assert "".join(ulog.msg_info_multiple_dict["long_text"][0]) == "ab" * 40000
    assert ulog.initial_parameters == {"MPC_XY_CRUISE": 5.0, "COM_RC_IN_MODE": 1}
    at = next(d for d in ulog.data_list if d.name == "all_types")
    got = {k: list(v) for k, v in at.data.items()}
    assert got == {"timestamp": [2_000_000, 2_000_300], "a": [-3, 0], "b": [60000, 0],
                   "c": [-20000, 0], "d": [4_000_000_000, 0], "e": [-5, 0],
                   "f": [-(2 ** 40), 0], "g": [0.125, 0.0], "h": [1, 0],
                   "v[0]": [1.0, 0.0], "v[1]": [2.0, 0.0], "v[2]": [3.0, -1.0],
                   "u": [255, 0]}
    other = next(d for d in ulog.data_list if d.name == "other")
    assert other.multi_id == 2 and list(other.data["x"]) == [0.5]
    (msg,) = ulog.logged_messages
    assert (msg.timestamp, msg.message, msg.log_level) == (2_000_200, "hello", ord("4"))


def test_a_message_over_the_formats_size_is_refused() -> None:
    w = ULogWriter(io.BytesIO())
    w.topic("t", [("uint64_t", "timestamp")])
    with pytest.raises(ValueError, match="above 65535"):
        w.text(0, "x" * 70000)


def test_the_subscriptions_open_the_data_once_with_or_without_data(tmp_path: Path) -> None:
    """start_data writes every topic's subscription once; the first data after it adds
    none (a file whose topics have no data still subscribes them)."""
    a, b = io.BytesIO(), io.BytesIO()
    for out, early in ((a, True), (b, False)):
        w = ULogWriter(out)
        w.topic("t", [("uint64_t", "timestamp"), ("float", "x")])
        if early:
            w.start_data()
            w.start_data()
        w.data("t", 10, 1.0)
    assert a.getvalue() == b.getvalue() and a.getvalue().count(b"\x00\x00t") == 1
    ulog = _read(a.getvalue(), tmp_path)
    assert list(ulog.data_list[0].data["x"]) == [1.0]


# ------------------------------------------------------------------ the mock's truth ULog


def test_the_mocks_truth_ulog_reads_back_with_pyulog(tmp_path: Path) -> None:
    """The mock's ground truth through the same encoder: PX4 SITL's ground-truth topics
    with the truth CSV's values, a status and a text at each mode or arming change."""
    from sitl_mock.truth import COLUMNS as TRUTH_COLUMNS
    from sitl_mock.truthulog import NAV_STATE as MOCK_NAV_STATE
    from sitl_mock.truthulog import truth_to_ulog

    rows = []
    for k, (mode, armed) in enumerate([("AUTO.LOITER", 0), ("AUTO.LOITER", 1),
                                       ("OFFBOARD", 1), ("OFFBOARD", 1)]):
        r = {c: "0" for c in TRUTH_COLUMNS}
        r.update(time_s=f"{1.0 + 0.02 * k}", mode=mode, armed=str(armed), q_w="1",
                 north_m=f"{0.5 * k}", rotor2_rad_s="700")
        rows.append(r)
    csv_path = tmp_path / "truth.csv"
    with open(csv_path, "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=TRUTH_COLUMNS)
        wr.writeheader()
        wr.writerows(rows)
    assert truth_to_ulog(csv_path, tmp_path / "truth.ulg", (47.0, 8.5, 400.0)) == 4
    ulog = ULog(str(tmp_path / "truth.ulg"))
    assert ulog.msg_info_dict["sys_name"] == "ibsmc-sim"
    lp = next(d for d in ulog.data_list if d.name == "vehicle_local_position_groundtruth")
    assert list(lp.data["timestamp"]) == [1_000_000, 1_020_000, 1_040_000, 1_060_000]
    assert list(lp.data["x"]) == [0.0, 0.5, 1.0, 1.5] and lp.data["ref_lat"][0] == 47.0
    rot = next(d for d in ulog.data_list if d.name == "ibsmc_rotors")
    assert list(rot.data["rotor_rad_s[2]"]) == [700.0] * 4
    st = next(d for d in ulog.data_list if d.name == "vehicle_status")
    assert list(st.data["nav_state"]) == [MOCK_NAV_STATE["AUTO.LOITER"]] * 2 + \
        [MOCK_NAV_STATE["OFFBOARD"]]
    assert [m.message for m in ulog.logged_messages] == [
        "mode AUTO.LOITER, disarmed", "mode AUTO.LOITER, armed", "mode OFFBOARD, armed"]


def test_the_mocks_converter_says_a_bad_truth_csv_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sitl_mock.truthulog import main

    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,armed\nnot-a-time,1\n")
    assert main([str(bad), str(tmp_path / "x.ulg")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("truthulog: error: ") and err.count("\n") == 1
    assert main([str(tmp_path / "missing.csv"), str(tmp_path / "x.ulg")]) == 2


def test_a_csv_that_is_not_a_truth_file_is_refused_and_writes_nothing(tmp_path: Path) -> None:
    from sitl_mock.truthulog import main as truthulog_main
    from sitl_mock.truthulog import truth_to_ulog

    bad = tmp_path / "flight.csv"
    bad.write_text("time_s,north_m\n1.0,0.0\n")
    out = tmp_path / "t.ulg"
    with pytest.raises(ValueError, match=rf"^{re.escape(str(bad))}:1: not an ibsmc-sim truth "
                                         r"CSV \(no column east_m, "):
        truth_to_ulog(bad, out)
    assert not out.exists()
    assert truthulog_main([str(bad), str(out)]) == 2 and not out.exists()
