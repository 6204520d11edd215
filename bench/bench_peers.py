"""The peers a user would pick instead, measured side by side: ``python -m bench --only peers``.

Three clients fly the same hover mission against the same mock (``python -m sitl_mock``
at ``--speed 1``, pinned to core 1) through the same relay, one after another, each at
50, 100 and 200 Hz of telemetry:

* ``ibsmc-fly`` on the default asyncio event loop;
* ``ibsmc-fly`` on uvloop (``bench/uvloop_fly.py``: the same entry point with uvloop's
  event-loop policy installed);
* the same IB-SMC loop written with MAVSDK-Python (``bench/mavsdk_peer.py``: telemetry
  subscriptions, ``Offboard.set_attitude``), the law and allocation from the library.

**Latency on the wire** (the relay, the same for all three): from the relay handing a
LOCAL_POSITION_NED datagram to the kernel to the kernel's receive stamp of the next
setpoint from the client (MAVSDK also re-sends its last setpoint at 20 Hz by itself: a
re-send that happens to come first is counted, which can only flatter it). **CPU**: the
client process's user + system time from /proc every second while airborne (MAVSDK 4's
C++ core runs in the same process). **Rate held**: the share of position updates
answered by a setpoint over the airborne window; a rate is held when it is >= 95 % and
the vehicle landed. Then a fleet of 10 at 50 Hz on each event loop
(:func:`bench.bench_fleet.fly_fleet`): latency p99 and CPU per vehicle.

The ratios are of figures measured in this run, on a machine shared with other work.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ibsmc_offboard.mavlink.framing import msgid_of, split_frames
from ibsmc_offboard.simflight import FLY_NICE, mock_command, stop_process

from .bench_fleet import SO_TIMESTAMPNS, _free_ports, _start, fly_fleet, verdict
from .bench_flight import _pinned, hover_mission, wait_sampling
from .table import Row, missing, row

ROOT = Path(__file__).resolve().parent.parent
SECTION = "peers"
INSTANCE = 88
MSG_LOCAL_POSITION_NED = 32
SETPOINT_IDS = (82, 84)
HELD_SHARE = 0.95


def relay(mock_port: int, client_port: int, out: Path) -> None:
    """Forward mock <-> client; time each position to the next setpoint (module doc)."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    m = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    m.bind(("127.0.0.1", mock_port))
    c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    c.bind(("127.0.0.1", 0))
    c.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    ep = select.epoll()
    ep.register(m.fileno(), select.EPOLLIN)
    ep.register(c.fileno(), select.EPOLLIN)
    mock_addr: tuple[str, int] | None = None
    client_addr = ("127.0.0.1", client_port)
    pending = math.nan
    lat: list[float] = []
    when: list[float] = []
    positions: list[float] = []
    print("relay ready", flush=True)
    anc = socket.CMSG_SPACE(16)
    while not stop.is_set():
        for fd, _ in ep.poll(0.2):
            if fd == m.fileno():
                data, mock_addr = m.recvfrom(65536)
                pos = any(msgid_of(fr) == MSG_LOCAL_POSITION_NED for fr in split_frames(data))
                t = time.time()
                c.sendto(data, client_addr)
                if pos:
                    positions.append(t)
                    pending = t
            else:
                data, cmsgs, _, addr = c.recvmsg(65536, anc)
                client_addr = addr
                ts = math.nan
                for level, kind, raw in cmsgs:
                    if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                        sec, nsec = struct.unpack("qq", raw[:16])
                        ts = sec + nsec * 1e-9
                if mock_addr is not None:
                    m.sendto(data, mock_addr)
                if (math.isfinite(pending) and math.isfinite(ts)
                        and any(msgid_of(fr) in SETPOINT_IDS for fr in split_frames(data))):
                    lat.append(ts - pending)
                    when.append(pending)
                    pending = math.nan
    out.write_text(json.dumps({"latency_s": lat, "t_s": when, "positions": positions}))


def fly_one(client: str, rate_hz: float, *, hold_s: float) -> dict[str, Any]:
    """One hover flight of ``client`` ("ibsmc", "uvloop", "mavsdk"); its figures."""
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        mission = hover_mission(tmp, hold_s)
        mock_side, client_port = _free_ports(2)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        rel = _start([sys.executable, "-m", "bench.bench_peers", "relay", str(mock_side),
                      str(client_port), str(tmp / "relay.json")], 1, tmp / "relay.log",
                     "relay ready")
        mock = None
        try:
            with open(tmp / "mock.log", "w") as mlog:
                mock = subprocess.Popen(mock_command(INSTANCE, 1.0, None, remote_port=mock_side,
                                                     gcs=False), stdout=mlog,
                                        stderr=subprocess.STDOUT, env=env, cwd=ROOT,
                                        preexec_fn=_pinned(1))
            if client == "mavsdk":
                cmd = [sys.executable, "-m", "bench.mavsdk_peer", "--connect",
                       f"udpin://127.0.0.1:{client_port}", "--mission", str(mission),
                       "--rate", f"{rate_hz:g}", "--out", str(tmp / "peer.json")]
            else:
                module = "bench.uvloop_fly" if client == "uvloop" else "ibsmc_offboard.cli.fly"
                cmd = [sys.executable, "-m", module, str(mission),
                       "--connect", f"udp://127.0.0.1:{client_port}", "--rate",
                       f"{rate_hz:g}", "--summary-json", str(tmp / "s.json"), "--nice",
                       str(FLY_NICE)]
            t0 = time.monotonic()
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    text=True, env=env, cwd=ROOT, preexec_fn=_pinned(0))
            phase = {"air": client == "mavsdk", "done": False}
            tail: list[str] = []

            def watch() -> None:
                assert proc.stdout is not None
                for line in proc.stdout:
                    tail.append(line)
                    del tail[:-10]
                    if "taking off" in line:
                        phase["air"] = True
                    elif "touchdown" in line or "mavsdk peer:" in line:
                        phase["done"] = True

            reader = threading.Thread(target=watch, daemon=True)
            reader.start()
            samples: list[tuple[float, float, float]] = []
            # MAVSDK's airborne window is cut from its own report afterwards
            wait_sampling(proc, 1.0, lambda: phase["air"] and not phase["done"], samples)
            wall = time.monotonic() - t0
            reader.join(2.0)
        finally:
            if mock is not None:
                stop_process(mock)
            stop_process(rel)
        wire = json.loads((tmp / "relay.json").read_text()) if (tmp / "relay.json").exists() \
            else {"latency_s": [], "t_s": [], "positions": []}
        if client == "mavsdk":
            res = json.loads((tmp / "peer.json").read_text()) if (tmp / "peer.json").exists() \
                else {}
            landed = bool(res.get("landed"))
            a0, a1 = res.get("air_from", math.nan), res.get("air_to", math.nan)
            samples = [s for s in samples if a0 <= s[0] <= a1]
            loop_ms = np.asarray(res.get("loop_latency_s", [])) * 1e3
            why = res.get("error", "")
        else:
            res = json.loads((tmp / "s.json").read_text()) if (tmp / "s.json").exists() else {}
            landed = res.get("exit_code") == 0
            loop_ms = np.array([res["latency"]["median_ms"]]) if res.get("latency") else \
                np.array([])
            why = res.get("reason", "")
    t_w = np.asarray(wire["t_s"])
    lat_ms = np.asarray(wire["latency_s"]) * 1e3
    # the airborne window: the middle of the answered record (take-off and landing trimmed)
    t_p = np.asarray(wire["positions"])
    answered = 0.0
    if t_w.size > 20:
        lo, hi = np.percentile(t_w, 20), np.percentile(t_w, 80)
        mid = (t_w >= lo) & (t_w <= hi)
        lat_ms = lat_ms[mid]
        answered = int(mid.sum()) / max(1, int(((t_p >= lo) & (t_p <= hi)).sum()))
    cpu = [(c1 - c0) / (t1 - t0) for (t0, c0, _), (t1, c1, _)
           in zip(samples, samples[1:], strict=False)]
    return {"client": client, "rate_hz": rate_hz, "landed": landed, "why": why,
            "wire_ms": lat_ms, "answered": answered, "cpu": cpu, "wall_s": wall,
            "loop_ms": loop_ms, "tail": "".join(tail)}


def _p(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else math.nan


def run(quick: bool = False, log: Callable[[str], None] | None = None) -> list[Row]:
    say = log or (lambda text: None)
    try:
        import mavsdk  # noqa: F401
    except ImportError as exc:
        return [missing(SECTION, "MAVSDK-Python peer", "ms", f"mavsdk not importable: {exc}")]
    uv = True
    try:
        import uvloop  # noqa: F401
    except ImportError:
        uv = False
    clients = ["ibsmc", *(["uvloop"] if uv else []), "mavsdk"]
    rates = (50.0,) if quick else (50.0, 100.0, 200.0)
    hold = 6.0 if quick else 10.0
    got: dict[tuple[str, float], dict[str, Any]] = {}
    for rate in rates:
        for c in clients:       # interleaved: the machine's minute is the same for all
            r = fly_one(c, rate, hold_s=hold)
            got[(c, rate)] = r
            say(f"  {c} at {rate:g} Hz: landed {r['landed']}, answered "
                f"{100 * r['answered']:.0f} %, wire median {_p(r['wire_ms'], 50):.2f} ms")
    out: list[Row] = []
    base = got[("ibsmc", 50.0)]
    names = {"ibsmc": "ibsmc-fly (asyncio)", "uvloop": "ibsmc-fly on uvloop",
             "mavsdk": "MAVSDK-Python peer (same law)"}
    for c in clients:
        r = got[(c, 50.0)]
        med, p99 = _p(r["wire_ms"], 50), _p(r["wire_ms"], 99)
        cpu = 100 * float(np.median(r["cpu"])) if r["cpu"] else math.nan
        bcpu = 100 * float(np.median(base["cpu"])) if base["cpu"] else math.nan
        held = [rt for rt in rates if got[(c, rt)]["landed"]
                and got[(c, rt)]["answered"] >= HELD_SHARE]
        ratio = (f"; {med / _p(base['wire_ms'], 50):.2f}x / {p99 / _p(base['wire_ms'], 99):.2f}x"
                 f" / {cpu / bcpu:.2f}x ibsmc-fly's median / p99 / CPU" if c != "ibsmc" else "")
        loop = (f"; in its Python loop median {_p(r['loop_ms'], 50):.2f}, p99 "
                f"{_p(r['loop_ms'], 99):.2f} ms" if c == "mavsdk" else "")
        out.append(row(SECTION, f"50 Hz: {names[c]}: telemetry->setpoint on the wire",
                       r["wire_ms"], "ms", detail=(
                           f"p99 {p99:.2f} ms; CPU {cpu:.1f} % of a core airborne; answered "
                           f"{100 * r['answered']:.0f} % of positions; highest rate held "
                           f"{max(held) if held else 0:g} Hz of "
                           f"{', '.join(f'{x:g}' for x in rates)}"
                           f"{'' if r['landed'] else '; DID NOT LAND: ' + str(r['why'])[:80]}"
                           f"{loop}{ratio}")))
    if not quick:
        for rate in rates[1:]:
            parts = []
            for c in clients:
                r = got[(c, rate)]
                parts.append(f"{c} p99 {_p(r['wire_ms'], 99):.2f} ms, "
                             f"{100 * (np.median(r['cpu']) if r['cpu'] else math.nan):.0f} % CPU, "
                             f"answered {100 * r['answered']:.0f} %"
                             f"{'' if r['landed'] else ' (not landed)'}")
            out.append(row(SECTION, f"{rate:g} Hz: wire median, ibsmc-fly (asyncio)",
                           got[("ibsmc", rate)]["wire_ms"], "ms", detail="; ".join(parts)))
    if uv:
        n = 5 if quick else 10
        for name, module in (("asyncio", "ibsmc_offboard.cli.fly"),
                             ("uvloop", "bench.uvloop_fly")):
            say(f"  fleet of {n} on {name}")
            f = fly_fleet(n, hold_s=6.0 if quick else 10.0, fly_module=module)
            holds, passes, why = verdict(f)
            cpu = 100 * float(np.median(f["cpu_airborne"])) if f["cpu_airborne"] else math.nan
            lat = f["latency"]
            out.append(row(SECTION, f"fleet of {n} at 50 Hz on {name}: telemetry->setpoint "
                           "(in ibsmc-fly)", [lat.get("median_ms", math.nan)], "ms",
                           spread="min-max", detail=(
                               f"p99 {lat.get('p99_ms', math.nan):.2f} ms; CPU {cpu / n:.1f} % "
                               f"of a core per vehicle; {f['landed']} of {n} landed"
                               f"{'' if passes else '; ' + why}")))
    return out


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "relay":
        relay(int(args[1]), int(args[2]), Path(args[3]))
        return 0
    from .table import format_table

    print(format_table(run("--quick" in args, log=print)))
    return 0


if __name__ == "__main__":
    with contextlib.suppress(KeyboardInterrupt):
        sys.exit(main())
