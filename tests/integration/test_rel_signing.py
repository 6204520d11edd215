"""Signing end to end (docs/reliability.md B2-B9): the mock with a key, SETUP_SIGNING, ibsmc-gcs.

Real processes and loopback sockets; mock instances 30-32. Counts come from the mock's
own counters (its codec's rejections, and ``acted``: what each sender's messages made the
vehicle do) read over its control channel.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _mockproc import ROOT
from _relrig import LOCAL, RawClient, fly_hover, rel_mock
from flight_rig import finish

from ibsmc_offboard.mavlink.codec import MavCodec, crc_extra_of
from ibsmc_offboard.mavlink.signing import (
    MAX_TIMESTAMP,
    SigningConfig,
    frame_signature_fields,
    key_fingerprint,
    load_signing_key,
    sign_frame,
    write_signing_key,
)

VENV_BIN = Path(sys.executable).parent
KEY_A = bytes(range(1, 33))
KEY_B = bytes(range(40, 72))
N_EACH = 1000          # unsigned frames per message kind (the bench sends 10,000)


def _key_file(tmp_path: Path, name: str, key: bytes) -> Path:
    path = tmp_path / name
    write_signing_key(path, key)
    return path


def test_gen_key_cli_writes_a_private_key_and_never_prints_it(tmp_path: Path) -> None:
    path = tmp_path / "vehicle.key"
    out = subprocess.run([sys.executable, "-m", "sitl_mock", "--gen-key", str(path)],
                         capture_output=True, text=True, cwd=ROOT, timeout=30)
    assert out.returncode == 0, out.stderr
    key = load_signing_key(path)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    assert key_fingerprint(key) in out.stdout and key.hex() not in out.stdout + out.stderr
    again = subprocess.run([sys.executable, "-m", "sitl_mock", "--gen-key", str(path)],
                           capture_output=True, text=True, cwd=ROOT, timeout=30)
    assert again.returncode == 2 and "never overwritten" in again.stderr
    assert load_signing_key(path) == key
    tool = subprocess.run([sys.executable, "-m", "ibsmc_offboard.cli.keytool",
                           "fingerprint", str(path)], capture_output=True, text=True,
                          cwd=ROOT, timeout=30)
    assert tool.stdout.strip() == key_fingerprint(key)


def test_signing_required_mock_accepts_no_unsigned_command_and_survives_forgery(
        tmp_path: Path) -> None:
    key_path = _key_file(tmp_path, "vehicle.key", KEY_A)
    # pymavlink clients that do not answer the lockstep: free-running
    with rel_mock(tmp_path, 30, 5.0, "--signing-key", str(key_path), "--log-level",
                  "debug", lockstep=False) as mock:
        assert f"signing required (key {key_fingerprint(KEY_A)})" in mock.proc.ready
        remote = (LOCAL, mock.offboard_port)
        good = RawClient(mock.client_port, remote, sysid=203, key=KEY_A, link_id=7)
        try:
            # the vehicle signs what it sends: our verifying codec hears its heartbeat
            hb = good.wait(lambda m: m.get_type() == "HEARTBEAT"
                           and m.get_srcSystem() == mock.sysid, what="signed heartbeat")
            assert hb._signed
            assert good.command(mock.sysid, 512, 148) == 0      # signed: acknowledged

            # B2: unsigned commands, B6: MAVLink 1, B7: unknown ids, from system 201
            bad = MavCodec(201, 190)
            batch: list[bytes] = []
            for i in range(N_EACH):
                batch += [bad.encode(x) for x in _cmds(bad, mock.sysid, i)]
                v1 = bad.mav.command_long_encode(mock.sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
                batch.append(v1.pack(bad.mav, force_mavlink1=True))
                batch.append(bytes((0xFD, 4, 0, 0, i % 256, 201, 190, 0xEE, 0xEE, 0x0E))
                             + b"\x01\x02\x03\x04\x55\xaa")
            # B3: a wrong key, and the right key with a corrupted signature (system 202)
            wrong = MavCodec(202, 190)
            wrong_signed = MavCodec(202, 190, signing=SigningConfig(KEY_B, link_id=3))
            right = MavCodec(204, 190, signing=SigningConfig(KEY_A, link_id=4))
            for _ in range(N_EACH):
                batch.append(wrong_signed.encode(wrong.mav.command_long_encode(
                    mock.sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)))
                f = bytearray(right.encode(right.mav.param_set_encode(
                    mock.sysid, 1, b"COM_OF_LOSS_T", 9.0, 9)))
                f[-1] ^= 0x5A
                batch.append(bytes(f))
            _send_packed(good, batch)

            # B5 at the vehicle: a forged frame claiming our stream with ts = 2^48 - 1
            unsigned = MavCodec(203, 190).encode(good.mav.command_long_encode(
                mock.sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            forged = sign_frame(KEY_B, unsigned, 7, MAX_TIMESTAMP,
                                crc_extra_of(76))
            good.send_bytes(forged)
            # B4: replay of one of our own genuine signed frames
            genuine = good.codec.encode(good.mav.command_long_encode(
                mock.sysid, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
            good.send_bytes(genuine)
            time.sleep(0.2)
            good.send_bytes(genuine)
            # genuine frames after the forgery are still accepted (100 of them)
            for _ in range(100):
                good.send(good.mav.command_long_encode(mock.sysid, 1, 512, 0, 148, 0, 0, 0,
                                                       0, 0, 0))
            st = mock.ctl.wait(lambda s: s["acted"].get("203", {}).get("command", 0) >= 102,
                               timeout_s=10, what="100 genuine commands after the forgery")
            codec = st["links"]["offboard"]["codec"]
            assert st["acted"].get("201") is None and st["acted"].get("202") is None
            assert st["acted"].get("204") is None
            # counted and refused (a loaded machine may drop a few datagrams in transit:
            # what matters is that none was accepted, above)
            assert codec["rejected_unsigned"] >= 0.8 * 6 * N_EACH
            assert codec["rejected_v1"] >= 0.8 * N_EACH
            assert codec["rejected_unknown"] >= 0.8 * N_EACH
            assert codec["bad_signature"] >= 0.8 * 2 * N_EACH + 1
            assert codec["replayed"] >= 1
            assert st["acted"]["203"]["command"] == 102        # 1 + 1 (not the replay) + 100
            assert not st["armed"] and st["mode"] == "AUTO.LOITER"
            assert st["signing"]["fingerprint"] == key_fingerprint(KEY_A)
            last_ts = max(frame_signature_fields(bytes(m.get_msgbuf()))[1]
                          for m in good.poll(0.2) if getattr(m, "_signed", False))
        finally:
            good.close()
        assert KEY_A.hex() not in mock.stderr()
    # B8: the timestamp persisted; a restart continues above it
    stored = int((tmp_path / "vehicle.key.ibsmc-sim.ts").read_text())
    assert stored >= last_ts
    with rel_mock(tmp_path, 30, 5.0, "--signing-key", str(key_path)) as mock:
        c = RawClient(mock.client_port, (LOCAL, mock.offboard_port), key=KEY_A)
        try:
            hb = c.wait(lambda m: m.get_type() == "HEARTBEAT", what="heartbeat after restart")
            assert frame_signature_fields(bytes(hb.get_msgbuf()))[1] > stored
        finally:
            c.close()


def test_a_signed_frame_replayed_onto_another_link_is_a_replay(tmp_path: Path) -> None:
    """B11: distinct link ids per link, and one stream table for all of them."""
    key_path = _key_file(tmp_path, "vehicle.key", KEY_A)
    with rel_mock(tmp_path, 30, 5.0, "--signing-key", str(key_path), gcs=True) as mock:
        assert mock.gcs_remote is not None and mock.gcs_port is not None
        off = RawClient(mock.client_port, (LOCAL, mock.offboard_port), sysid=205, key=KEY_A,
                        link_id=7)
        gcs = RawClient(mock.gcs_remote, (LOCAL, mock.gcs_port), sysid=206, key=KEY_A,
                        link_id=8)
        try:
            ids = set()
            for c in (off, gcs):
                hb = c.wait(lambda m: m.get_type() == "HEARTBEAT"
                            and m.get_srcSystem() == mock.sysid, what="signed heartbeat")
                assert hb._signed
                ids.add(frame_signature_fields(bytes(hb.get_msgbuf()))[0])
            assert len(ids) == 2                       # the vehicle's links: distinct ids

            def commands(st: dict[str, object]) -> int:
                acted = st["acted"]
                assert isinstance(acted, dict)
                return int(acted.get("205", {}).get("command", 0))

            frame = off.codec.encode(off.mav.command_long_encode(
                mock.sysid, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
            off.send_bytes(frame)
            mock.ctl.wait(lambda s: commands(s) == 1, what="the genuine command")
            gcs.send_bytes(frame)                      # heard on one link, replayed on another
            st = mock.ctl.wait(lambda s: s["links"]["gcs"]["codec"]["replayed"] >= 1,
                               what="the cross-link replay counted")
            # the same sender's next frame on the other link continues its stream
            gcs.send_bytes(off.codec.encode(off.mav.command_long_encode(
                mock.sysid, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)))
            st = mock.ctl.wait(lambda s: commands(s) >= 2, what="the next genuine frame")
            assert commands(st) == 2                   # the replay was not acted on
            assert st["links"]["gcs"]["codec"]["replayed"] == 1
        finally:
            off.close()
            gcs.close()


@pytest.mark.parametrize("case", ["vehicle signs, we do not", "we sign, vehicle does not",
                                  "another key"])
def test_a_signing_mismatch_is_named_at_the_first_unanswered_command(
        tmp_path: Path, case: str) -> None:
    vehicle_key = _key_file(tmp_path, "vehicle.key", KEY_A)
    ours = {"vehicle signs, we do not": None, "we sign, vehicle does not": KEY_A,
            "another key": KEY_B}[case]
    mock_args = [] if case == "we sign, vehicle does not" else ["--signing-key",
                                                                 str(vehicle_key)]
    fly_args = [] if ours is None else ["--signing-key",
                                        str(_key_file(tmp_path, "ours.key", ours))]
    expect = {"vehicle signs, we do not": "give --signing-key with its key",
              "we sign, vehicle does not": "the vehicle's messages are unsigned",
              "another key": "signs with another key"}[case]
    with rel_mock(tmp_path, 30, 5.0, *mock_args) as mock:
        t0 = time.monotonic()
        rc, out, err = finish(fly_hover(tmp_path, mock.client_port, *fly_args), 60)
        took = time.monotonic() - t0
        st = mock.ctl.status()
    assert rc == 3 and expect in err, err[-2000:]
    assert err.strip().splitlines()[-1].startswith("ibsmc-fly: error:")
    assert "Traceback" not in err and took < 20.0, took
    assert not st["armed"] and not any(st["acted"].get(k, {}).get("setpoint")
                                       for k in st["acted"])


def _cmds(codec: MavCodec, target: int, i: int) -> list[object]:
    m = codec.mav
    return [
        m.command_long_encode(target, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        m.command_int_encode(target, 1, 0, 176, 0, 0, 1, 4, 3, 0, 0, 0, 0.0),
        m.set_mode_encode(target, 1, (4 << 16) | (6 << 24)),
        m.set_position_target_local_ned_encode(i, target, 1, 1, 2552, 0.0, 0.0, -2.0,
                                               0, 0, 0, 0, 0, 0, 0.0, 0.0),
        m.setup_signing_encode(target, 1, list(KEY_B), 1),
        m.param_set_encode(target, 1, b"COM_OF_LOSS_T", 7.0, 9),
    ]


def _send_packed(c: RawClient, frames: list[bytes], mtu: int = 1400) -> None:
    """Many frames per datagram (as PX4 packs them), paced so the loopback keeps up."""
    batch = b""
    sent = 0
    for f in frames:
        if len(batch) + len(f) > mtu:
            c.send_bytes(batch)
            batch = b""
            sent += 1
            if sent % 5 == 0:
                time.sleep(0.002)
        batch += f
    if batch:
        c.send_bytes(batch)


def _provision(url: str, new: Path | None, *, current: Path | None = None,
               timeout_s: float = 6.0, disable: bool = False) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "ibsmc_offboard.cli.keytool",
           "disable" if disable else "provision"]
    if new is not None:
        cmd.append(str(new))
    cmd += ["--connect", url, "--timeout", str(timeout_s)]
    if current is not None:
        cmd += ["--current-key", str(current)]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=60)


def test_setup_signing_provisions_changes_and_disables_the_key_as_px4(tmp_path: Path) -> None:
    vehicle_key = tmp_path / "sd" / "mavlink-signing-key.bin"
    vehicle_key.parent.mkdir()
    key_a = _key_file(tmp_path, "a.key", KEY_A)
    key_b = _key_file(tmp_path, "b.key", KEY_B)
    with rel_mock(tmp_path, 31, 5.0, "--signing-key", str(vehicle_key), "--param",
                  "COM_DISARM_PRFLT=-1", "--log-level", "info", gcs=True) as mock:
        assert "signing off (SETUP_SIGNING provisions" in mock.proc.ready
        # the offboard side listens: SETUP_SIGNING arriving on the GCS link must never
        # be forwarded to it
        off = RawClient(mock.client_port, (LOCAL, mock.offboard_port), sysid=250)
        # listen where the GCS link sends (PX4 keeps its first partner: each run of the
        # tool must come from the same port)
        url = f"udp://{LOCAL}:{mock.gcs_remote}"
        try:
            off.wait(lambda m: m.get_type() == "HEARTBEAT", what="heartbeat")
            mock.ctl.wait(lambda s: s["estimate"]["xy_valid"], what="a position estimate")
            assert off.command(mock.sysid, 400, 1) == 0                   # armed
            armed = _provision(url, key_a)
            assert armed.returncode == 4 and "refused while armed" in armed.stdout
            assert mock.ctl.status()["signing"]["enabled"] is False
            assert off.command(mock.sysid, 400, 0) == 0                   # disarmed
            first = _provision(url, key_a)                                # no key yet
            assert first.returncode == 0, first.stdout + first.stderr
            assert key_fingerprint(KEY_A) in first.stdout
            st = mock.ctl.status()
            assert st["signing"]["fingerprint"] == key_fingerprint(KEY_A)
            assert load_signing_key(vehicle_key) == KEY_A                 # on the "SD card"
            assert stat.S_IMODE(os.stat(vehicle_key).st_mode) == 0o600
            # with a key in place an unsigned change is refused (signing required: it
            # never reaches the handler), a signed one is applied
            unsigned = _provision(url, key_b, timeout_s=2.0)
            assert unsigned.returncode == 3
            assert mock.ctl.status()["signing"]["fingerprint"] == key_fingerprint(KEY_A)
            changed = _provision(url, key_b, current=key_a)
            assert changed.returncode == 0, changed.stdout + changed.stderr
            assert mock.ctl.status()["signing"]["fingerprint"] == key_fingerprint(KEY_B)
            assert load_signing_key(vehicle_key) == KEY_B
            # an all-zero key: unsigned refused, signed with the current key disables
            assert _provision(url, None, current=key_a, disable=True,
                              timeout_s=2.0).returncode == 3
            off_cmd = _provision(url, None, current=key_b, disable=True)
            assert off_cmd.returncode == 0, off_cmd.stdout + off_cmd.stderr
            st = mock.ctl.status()
            assert st["signing"]["enabled"] is False and not vehicle_key.exists()
            # broadcast is applied (no key: first provisioning); another target is not
            target_other = off.mav.setup_signing_encode(99, 1, list(KEY_B), 1)
            off.send(target_other)
            off.send(off.mav.setup_signing_encode(0, 0, list(KEY_A), 1))
            st = mock.ctl.wait(lambda s: s["signing"]["enabled"], what="broadcast applied")
            assert st["signing"]["fingerprint"] == key_fingerprint(KEY_A)
            assert st["signing"]["setups_refused"] >= 2
            seen = off.poll(0.3)
            assert all(m.get_msgId() != 256 for m in seen)
        finally:
            off.close()
        text = mock.stderr()
        for key in (KEY_A, KEY_B):
            assert key.hex() not in text and repr(key) not in text
        assert "SETUP_SIGNING refused: refused while armed" in text


def test_ibsmc_gcs_signs_for_mavsdk_against_a_signing_required_mock(tmp_path: Path) -> None:
    key_path = _key_file(tmp_path, "k.key", KEY_A)
    with rel_mock(tmp_path, 32, 5.0, "--signing-key", str(key_path), gcs=True,
                  lockstep=False) as mock:   # no flight: the GCS on wall time
        url = f"udp://{LOCAL}:{mock.gcs_remote}"      # listen where the GCS link sends
        gcs = str(VENV_BIN / "ibsmc-gcs")
        unsigned = subprocess.run([gcs, "--connect", url, "--abort", "hold", "--timeout",
                                   "4"], capture_output=True, text=True, timeout=60)
        st = mock.ctl.status()
        assert unsigned.returncode == 3, unsigned.stdout + unsigned.stderr
        assert st["links"]["gcs"]["codec"]["rejected_unsigned"] > 0
        assert not any(v.get("command") for v in st["acted"].values())
        signed = subprocess.run([gcs, "--connect", url, "--abort", "land", "--timeout", "8",
                                 "--signing-key", str(key_path)], capture_output=True,
                                text=True, timeout=60)
        assert signed.returncode == 0, signed.stdout + signed.stderr
        assert "ACCEPTED, vehicle now in AUTO.LAND" in signed.stdout
        assert KEY_A.hex() not in signed.stdout + signed.stderr
        st = mock.ctl.status()
        assert st["mode"] == "AUTO.LAND"
        assert sum(v.get("command", 0) for v in st["acted"].values()) >= 1
        assert (tmp_path / "k.key.ibsmc-gcs.ts").exists()
