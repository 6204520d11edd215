"""The uplink on a 57600-baud radio, signed (docs/reliability.md C8).

A SiK radio at 57600 baud 8N1 carries 5760 B/s; ibsmc-fly's uplink may take at most half
of it. ``ibsmc-fly`` checks its budget before it opens the link (serial URLs carry their
baud, ``--link-baud`` names a radio behind a UDP bridge), and in flight the mock (instance
38) counts the bytes it receives on a link that serialises at 57600 baud both ways.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from _mockproc import ROOT
from _reactions import observe
from _relrig import fly_hover, rel_mock
from flight_rig import finish, hover_mission

from ibsmc_offboard.flight import UPLINK_SHARE, uplink_bytes_per_s
from ibsmc_offboard.flightlog import read_flight_log
from ibsmc_offboard.mavlink.signing import write_signing_key

KEY = bytes(range(100, 132))
BAUD = 57600
CAPACITY = BAUD / 10.0                     # bytes/s, 8N1
SPEED = 6.0


def _fly_cli(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    mission = hover_mission(tmp_path, hold_s=5.0)
    return subprocess.run([sys.executable, "-m", "ibsmc_offboard.cli.fly", str(mission),
                           *args], capture_output=True, text=True, cwd=ROOT, timeout=60)


@pytest.mark.parametrize("connect", ["udp://127.0.0.1:14997", "serial:///dev/null:57600"])
def test_a_rate_the_radio_cannot_carry_is_refused_before_the_link_opens(
        tmp_path: Path, connect: str) -> None:
    key = tmp_path / "k.key"
    write_signing_key(key, KEY)
    extra = ["--link-baud", str(BAUD)] if connect.startswith("udp") else []
    r = _fly_cli(tmp_path, "--connect", connect, *extra, "--signing-key", str(key),
                 "--rate", "50")
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "57600-baud" in lines[0] and "(signed)" in lines[0]
    assert "use --rate 28 or less" in lines[0], lines[0]
    # what fits is accepted: the same check passes at 28 Hz (the flight then finds no
    # vehicle on /dev/null or the empty port: a link error, not a budget one)
    ok = _fly_cli(tmp_path, "--connect", connect, *extra, "--signing-key", str(key),
                  "--rate", "28", "--timeout", "1")
    assert "baud link" not in ok.stderr and ok.returncode != 0, ok.stderr


def test_a_signed_flight_fits_half_a_57600_baud_radio(tmp_path: Path) -> None:
    key = tmp_path / "k.key"
    write_signing_key(key, KEY)
    gains = str(ROOT / "configs" / "gains_radio.yaml")
    # free-running: a radio's budget is a real flight's, without the lockstep's answers
    with rel_mock(tmp_path, 38, SPEED, "--signing-key", str(key), "--link-offboard",
                  f"baud={BAUD}", lockstep=False) as mock:
        fly = fly_hover(tmp_path, mock.client_port, "--signing-key", str(key), "--rate",
                        "20", "--link-baud", str(BAUD), "--gains", gains, hold_s=12.0)
        try:
            st = mock.ctl.wait(lambda s: s["mode"] == "OFFBOARD" and s["armed"]
                               and not s["landed"], timeout_s=60, what="an OFFBOARD hover")
            t_air = st["t"]
            a = mock.ctl.wait(lambda s: s["t"] >= t_air + 3.0, what="3 s of hover")
            b = mock.ctl.wait(lambda s: s["t"] >= a["t"] + 6.0, what="6 s more")
        finally:
            rc, out, err = finish(fly, 90)
    assert rc == 0, err[-2000:]
    # the position stream slowed to fit the radio: the operator is told the real rate
    assert "warning: the control runs at 1" in err and "not the 20 Hz asked for" in err
    up = (b["links"]["offboard"]["bytes_in"] - a["links"]["offboard"]["bytes_in"]) \
        / (b["t"] - a["t"])
    log = read_flight_log(tmp_path / "fly.csv")
    # the control runs on each position sample: PX4 slows its streams to fit half the
    # baud (Mavlink::update_rate_mult), so the setpoint rate may be below --rate
    rate = sum(1 for r in log.rows if a["t"] <= r["time_s"] < b["t"]) / (b["t"] - a["t"])
    predicted = uplink_bytes_per_s(rate, "ibsmc", True)
    print(f"uplink {up:.0f} B/s ({100 * up / CAPACITY:.1f} % of {BAUD} baud) at "
          f"{rate:.1f} setpoints/s; the budget's model predicts {predicted:.0f} B/s, at "
          f"20 Hz {uplink_bytes_per_s(20.0, 'ibsmc', True):.0f} B/s")
    assert up <= UPLINK_SHARE * CAPACITY
    # the model is an upper bound (payloads at full length: MAVLink 2 trims trailing
    # zeros, e.g. of the short names in NAMED_VALUE_FLOAT)
    assert 0.75 * predicted <= up <= 1.02 * predicted
    assert rate >= 2.0
    assert b["links"]["offboard"]["codec"]["rejected_unsigned"] == 0
    # the setpoint stream never fell below 2 Hz (PX4's offboard minimum) while flying
    rows = [r for r in log.rows if r["phase"] != "failsafe"]
    times = [r["time_s"] for r in rows]
    gaps = [t1 - t0 for t0, t1 in zip(times, times[1:], strict=False)]
    print(f"setpoints: {len(times)}, largest gap {max(gaps):.3f} s")
    assert max(gaps) <= 0.5
    observe("radio", f"--rate 20: {rate:.0f} setpoints/s (the stream slowed), uplink "
                     f"{up / 1e3:.2f} kB/s = {100 * up / CAPACITY:.0f} % of "
                     f"{CAPACITY / 1e3:.2f} kB/s; largest setpoint gap {max(gaps):.2f} s; "
                     f"landed (exit {rc})")
