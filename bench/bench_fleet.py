"""How many vehicles one ``ibsmc-fly`` flies at 50 Hz: ``python -m bench --only fleet``.

For a fleet of N, on a machine with two cores or more:

* **the vehicles**: N mock PX4 instances (:class:`sitl_mock.sim.Simulator`, the code
  ``python -m sitl_mock --instance i`` runs, with its defaults: 500 Hz physics, sensor
  noise, PX4's onboard streams) in one "farm" process at ``--speed 1`` (real time, so
  that 50 Hz means 50 Hz of wall time), pinned to core 1. In one process they share warm
  caches: ten real-time mocks cost about 30 % of a core there, against 15 % each as
  separate processes on this kind of VM. Each mock's clock starts at a random point of
  the 20 ms period, as independent vehicles' do (started together, all N would send their
  telemetry in the same millisecond, every tick);
* **a relay** (its own process, core 1) between every mock and ``ibsmc-fly``. It forwards
  every datagram both ways and measures the *wire* latency: from the moment it hands a
  LOCAL_POSITION_NED datagram to the kernel for ``ibsmc-fly`` (wall clock just before
  ``sendto``) to the kernel's receive timestamp (SO_TIMESTAMPNS) of the setpoint that
  answers it (SET_ATTITUDE_TARGET with the same ``time_boot_ms``). This counts what
  ``ibsmc-fly``'s own figure cannot: the datagram's wait in the socket while the process
  serves the other vehicles, its wake-up, and both loopback hops;
* **ibsmc-fly**: one process, pinned to core 0 (``taskset -c 0``) at SCHED_FIFO 50
  (``chrt -f 50``: the core to itself, see :data:`FLY_FIFO`; ``--fifo 0`` for the default
  scheduler at ``--nice -10``), one ``--connect`` per vehicle, the hover mission (hold
  ``hold_s``) for every vehicle. The farm and the relay run at nice -10.

A fleet *holds 50 Hz* when every vehicle lands (exit 0) and sends its setpoints at 50 Hz
of its own (vehicle) time, none lost (setpoints over the log's duration within 2 % of the
rate, for every vehicle), with the mocks keeping real time: their clock is honest (it
gives way rather than run ahead of its inputs, :mod:`sitl_mock.clock`), so a farm that
cannot hold ``--speed 1`` slows its vehicles' time instead of failing them; the run
reports the slowest mock's achieved real-time factor and, below :data:`FARM_RTF_MIN`,
says the farm, not the client, was the limit (50 Hz of vehicle time was then less than
50 Hz of wall time). It *passes* when besides the 99th
percentile of ``ibsmc-fly``'s telemetry-to-setpoint latency is under 5 ms, all vehicles
pooled. That latency runs from the moment the event loop read the LOCAL_POSITION_NED
datagram (:attr:`Link.last_arrival_s`) to the setpoint's ``sendto``, so the time a
datagram waits while the process serves the other vehicles counts; the wire
latency (above) adds the wake-up and the kernel, and is reported beside it with the floor
this machine sets for any process: the same path with a trivial UDP echo in place of
``ibsmc-fly`` (:func:`echo_floor`). On a shared VM both are dominated by the host's
scheduling of the virtual CPUs (tens of milliseconds a few times a second).

Size: about 610 lines, one subject: the fleet benchmark, whose three parts (the mocks'
farm process, the client alone on canned telemetry, and the run that pins, flies, merges
the farms' reports and judges which side limits) run as one command and share its
figures' definitions.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import random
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
from ibsmc_offboard.progress import Progress
from ibsmc_offboard.simflight import FLY_NICE, stop_process

from .bench_flight import _pinned, hover_mission, wait_sampling
from .table import Row, missing, row

ROOT = Path(__file__).resolve().parent.parent
SECTION = "fleet"
BASE_INSTANCE = 100           # mock instances 100.. (ports 14680..), system ids 101..
MSG_LOCAL_POSITION_NED = 32
SETPOINT_IDS = (82, 84)       # SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED
P99_MAX_MS = 5.0
#: the slowest mock's achieved real-time factor below which a fleet's 50 Hz (of vehicle
#: time) is not 50 Hz of wall time: the farm, not the client, limits that run
FARM_RTF_MIN = 0.97
#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; asm-generic/socket.h), not in Python's socket
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
FLY_CORE, SIM_CORE = 0, 1
#: SCHED_FIFO priority of ibsmc-fly (``chrt -f``): "one core" for the fleet means a core
#: the client has to itself, as a companion computer gives its control process (PX4's own
#: modules run at real-time priorities); pinning alone leaves it sharing core 0 with
#: whatever else runs there. None (``--fifo 0``): the default scheduler at nice -10.
FLY_FIFO: int | None = 50


def _verdict(ok: bool) -> Callable[[float], bool]:
    """A row's check that says what was already decided (``ok``), whatever its median."""
    return lambda _median: ok


def _time_boot_ms(frame: bytes) -> int:
    """The first payload field (uint32 time_boot_ms in the messages used here)."""
    head = 10 if frame[0] == 0xFD else 6
    return int.from_bytes(frame[head:head + min(4, frame[1])].ljust(4, b"\0"), "little")


# ------------------------------------------------------------------------- farm


async def _farm(n: int, base: int, remote_ports: list[int], speed: float) -> dict[str, Any]:
    from sitl_mock.config import SimConfig
    from sitl_mock.sim import Simulator

    # seeds follow the instance, so a farm split over processes flies the same vehicles
    first = base - BASE_INSTANCE
    sims = [Simulator(SimConfig(speed=speed, instance=base + i, gcs=False,
                                seed=first + i + 1, offboard_remote_port=remote_ports[i],
                                stats_interval_s=1e9))
            for i in range(n)]
    for s in sims:
        await s.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async def staggered(sim: Any, delay_s: float) -> None:
        await asyncio.sleep(delay_s)
        await sim.run()

    # independent vehicles are not phase-locked: each mock's clock starts at a random
    # point of the 20 ms period (seeded); started together, every mock would send its
    # LOCAL_POSITION_NED in the same millisecond and the client would see N datagrams at
    # once, every tick: a worst case no real fleet has
    rng = random.Random(n if first == 0 else n * 1000 + first)
    tasks = [asyncio.create_task(staggered(s, rng.uniform(0.0, 0.02))) for s in sims]
    print(f"farm ready: {n} mocks, instances {base}..{base + n - 1}", flush=True)
    c0, w0 = time.process_time(), time.perf_counter()
    await stop.wait()
    cpu = (time.process_time() - c0) / (time.perf_counter() - w0)
    for s in sims:
        s.stop()
    await asyncio.gather(*tasks, return_exceptions=True)
    # the mocks' honest clock gives way when the farm cannot hold real time (the
    # achieved real-time factor falls; sitl_mock.clock.Pacer counts the times)
    out = {"gave_way": [s.pacer.slips for s in sims],
           "cpu_share": cpu, "rtf": [s.stats.rtf for s in sims]}
    for s in sims:
        await s.close()
    return out


# ------------------------------------------------------------------------ relay


def _relay(pairs: list[tuple[int, int]], out: Path) -> None:
    """Forward mock <-> ibsmc-fly for every (mock-side port, fly port); see the module doc."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    ep = select.epoll()
    to_mock: dict[int, tuple[socket.socket, socket.socket, tuple[str, int], int]] = {}
    to_fly: dict[int, tuple[socket.socket, socket.socket, int]] = {}
    mock_addr: dict[int, tuple[str, int]] = {}
    sent: list[dict[int, float]] = [{} for _ in pairs]
    lat: list[list[float]] = [[] for _ in pairs]
    when: list[list[float]] = [[] for _ in pairs]
    for i, (mport, fport) in enumerate(pairs):
        m = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        m.bind(("127.0.0.1", mport))
        f = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        f.bind(("127.0.0.1", 0))
        f.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        to_mock[m.fileno()] = (m, f, ("127.0.0.1", fport), i)
        to_fly[f.fileno()] = (f, m, i)
        ep.register(m.fileno(), select.EPOLLIN)
        ep.register(f.fileno(), select.EPOLLIN)
    print("relay ready", flush=True)
    anc = socket.CMSG_SPACE(16)
    purge = time.time() + 2.0
    while not stop.is_set():
        for fd, _ in ep.poll(0.2):
            if fd in to_mock:
                m, f, fly_addr, i = to_mock[fd]
                data, addr = m.recvfrom(65536)
                mock_addr[i] = addr
                stamps = [_time_boot_ms(fr) for fr in split_frames(data)
                          if msgid_of(fr) == MSG_LOCAL_POSITION_NED]
                t = time.time()
                f.sendto(data, fly_addr)
                for tbm in stamps:
                    sent[i][tbm] = t
            else:
                f, m, i = to_fly[fd]
                data, cmsgs, _, _ = f.recvmsg(65536, anc)
                ts = math.nan
                for level, kind, raw in cmsgs:
                    if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                        sec, nsec = struct.unpack("qq", raw[:16])
                        ts = sec + nsec * 1e-9
                if i in mock_addr:
                    m.sendto(data, mock_addr[i])
                for fr in split_frames(data):
                    if msgid_of(fr) in SETPOINT_IDS:
                        t0 = sent[i].pop(_time_boot_ms(fr), None)
                        if t0 is not None and math.isfinite(ts):
                            lat[i].append(ts - t0)
                            when[i].append(t0)
        now = time.time()
        if now > purge:
            purge = now + 2.0
            for d in sent:
                for k in [k for k, t in d.items() if now - t > 2.0]:
                    del d[k]
    out.write_text(json.dumps({"latency_s": lat, "t_s": when}))


# ---------------------------------------------------------------------- one run


def _free_ports(n: int) -> list[int]:
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


def _start(cmd: list[str], core: int | None, log: Path, ready: str, timeout_s: float = 60.0,
           fifo: int | None = None) -> subprocess.Popen[str]:
    """Start a helper (farm, relay) pinned to ``core`` at nice -10 (or SCHED_FIFO ``fifo``);
    wait for its ready line."""
    pin = _pinned(core, fifo)

    def setup() -> None:
        if pin is not None:
            pin()
        with contextlib.suppress(OSError):
            os.nice(FLY_NICE)               # the vehicles keep time as the client does

    with open(log, "w") as err:             # the child keeps its own copy of the file
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, cwd=ROOT,
                                env=dict(os.environ, PYTHONUNBUFFERED="1"), preexec_fn=setup)
    assert proc.stdout is not None
    got, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if got else ""
    if ready not in line:
        stop_process(proc)
        raise RuntimeError(f"{cmd[2:4]} did not start: {line!r} {log.read_text()[-500:]}")
    return proc


def farm_split(n: int, farms: int) -> list[tuple[int, int, int]]:
    """The mocks of a fleet of ``n`` over ``farms`` processes: (first index, count, core)
    each, the first farm (the larger half) on :data:`SIM_CORE`, the second on
    :data:`FLY_CORE` (see :func:`fly_fleet`)."""
    farms = max(1, min(farms, n, 2))
    counts = [n - n // 2, n // 2] if farms == 2 else [n]
    out, first = [], 0
    for j, k in enumerate(counts):
        out.append((first, k, SIM_CORE if j == 0 else FLY_CORE))
        first += k
    return out


def merge_farms(outs: list[dict[str, Any]]) -> dict[str, Any]:
    """The farms' reports as one: the mocks' lists joined in instance order, CPU per farm."""
    if not outs:
        return {}
    return {"gave_way": [g for o in outs for g in o.get("gave_way", [])],
            "rtf": [x for o in outs for x in o.get("rtf", [])],
            "cpu_share": sum(o.get("cpu_share", 0.0) for o in outs),
            "cpu_shares": [o.get("cpu_share", math.nan) for o in outs]}


def fly_fleet(n: int, *, hold_s: float = 10.0, rate_hz: float = 50.0,
              fifo: int | None = FLY_FIFO, farm_fifo: int | None = None,
              fly_module: str = "ibsmc_offboard.cli.fly", farms: int = 1) -> dict[str, Any]:
    """One fleet flight of ``n`` vehicles (module doc); its figures. ``fly_module``: the
    client's entry point (``bench.uvloop_fly``: the same on uvloop). ``farms`` 2: the mocks
    in two farm processes, one on each core (:func:`farm_split`); the one on the client's
    core runs at nice -10 under the client's SCHED_FIFO, so it has only the time the
    client leaves (with ``fifo`` None the two compete: the client's figure is then not
    its own)."""
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        mission = hover_mission(tmp, hold_s)
        ports = _free_ports(2 * n)
        mock_side, fly_ports = ports[:n], ports[n:]
        relay = _start([sys.executable, "-m", "bench.bench_fleet", "relay", "--pairs",
                        ",".join(f"{a}:{b}" for a, b in zip(mock_side, fly_ports, strict=True)),
                        "--out", str(tmp / "relay.json")], SIM_CORE, tmp / "relay.log",
                       "relay ready")
        farm_procs: list[subprocess.Popen[str]] = []
        split = farm_split(n, farms)
        try:
            for j, (first, k, core) in enumerate(split):
                farm_procs.append(_start(
                    [sys.executable, "-m", "bench.bench_fleet", "farm", "--n", str(k),
                     "--base", str(BASE_INSTANCE + first), "--remote-ports",
                     ",".join(map(str, mock_side[first:first + k])),
                     "--out", str(tmp / f"farm{j}.json")],
                    core, tmp / f"farm{j}.log", "farm ready", fifo=farm_fifo))
            cmd = [sys.executable, "-m", fly_module, str(mission),
                   *[a for p in fly_ports for a in ("--connect", f"udp://127.0.0.1:{p}")],
                   "--rate", f"{rate_hz:g}", "--summary-json", str(tmp / "fleet.json"),
                   "--nice", str(FLY_NICE), "--timeout", "60",
                   *(["--fleet", "1"] if n == 1 else [])]     # the fleet's JSON, even for one
            t0 = time.monotonic()
            fly = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                   text=True, cwd=ROOT, preexec_fn=_pinned(FLY_CORE, fifo),
                                   env=dict(os.environ, PYTHONUNBUFFERED="1"))
            marks = {"up": 0, "down": 0}
            tail: list[str] = []

            def watch() -> None:
                assert fly.stderr is not None
                for line in fly.stderr:
                    tail.append(line)
                    del tail[:-20]
                    if "taking off" in line:
                        marks["up"] += 1
                    elif "touchdown" in line:
                        marks["down"] += 1

            reader = threading.Thread(target=watch, daemon=True)
            reader.start()
            samples: list[tuple[float, float, float]] = []
            _, usage = wait_sampling(fly, 1.0, lambda: marks["up"] >= n and marks["down"] == 0,
                                     samples)
            code = fly.returncode
            wall = time.monotonic() - t0
            reader.join(2.0)
        finally:
            for farm in farm_procs:
                stop_process(farm)
            stop_process(relay)
        summary = json.loads((tmp / "fleet.json").read_text()) if (tmp / "fleet.json").exists() \
            else {}
        wire = json.loads((tmp / "relay.json").read_text()) if (tmp / "relay.json").exists() \
            else {"latency_s": []}
        farm_out = merge_farms([json.loads((tmp / f"farm{j}.json").read_text())
                                for j in range(len(split))
                                if (tmp / f"farm{j}.json").exists()])
    vehicles = summary.get("vehicles", [])
    rates = [v["setpoints_sent"] / v["summary"]["duration_s"] for v in vehicles
             if v.get("summary") and v["summary"].get("duration_s")]
    wire_ms = np.array([x for v in wire["latency_s"] for x in v]) * 1e3
    period = summary.get("period", {})
    shares = [(c1 - c0) / (t1 - t0) for (t0, c0, _), (t1, c1, _)
              in zip(samples, samples[1:], strict=False)]
    landed = sum(1 for v in vehicles if v.get("exit_code") == 0)
    return {
        "n": n, "exit_code": code, "landed": landed, "wall_s": wall, "tail": "".join(tail),
        "latency": summary.get("latency", {}), "period": period,
        "wire_ms": wire_ms, "wire_per_vehicle": [len(v) for v in wire["latency_s"]],
        "wire_raw": wire,
        "cpu_airborne": shares, "rss_mb": samples[-1][2] if samples else math.nan,
        "cpu_s": usage.ru_utime + usage.ru_stime, "farm": farm_out, "rates_hz": rates,
        "vehicles": [{"exit_code": v.get("exit_code"), "reason": v.get("reason")}
                     for v in vehicles],
    }


def client_alone(n: int, seconds: float, fifo: int | None) -> dict[str, Any]:
    """:func:`bench.bench_loop.client_capacity` in a process pinned as ``ibsmc-fly`` is."""
    proc = subprocess.run([sys.executable, "-m", "bench.bench_loop", "capacity", str(n),
                           str(seconds)], capture_output=True, text=True, cwd=ROOT,
                          preexec_fn=_pinned(FLY_CORE, fifo), timeout=120 + 3 * seconds)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    return dict(json.loads(lines[-1])) if lines else {}


def farm_rtf(r: dict[str, Any]) -> float:
    """The slowest mock's achieved real-time factor (NaN: not known)."""
    return min(r["farm"].get("rtf") or [math.nan])


def verdict(r: dict[str, Any], rate_hz: float = 50.0) -> tuple[bool, bool, str]:
    """(holds 50 Hz, passes, why not): see the module doc."""
    if r["landed"] < r["n"]:
        # say why: the client's own reasons, most common first (a farm that stalls shows
        # as telemetry gaps and stale telemetry on the client's side)
        why: dict[str, int] = {}
        for v in r.get("vehicles", []):
            if v.get("exit_code") != 0:
                k = str(v.get("reason", "?")).split(":")[0][:60]
                why[k] = why.get(k, 0) + 1
        top = "; ".join(f"{n} x {k}" for k, n in sorted(why.items(), key=lambda kv: -kv[1])[:2])
        return False, False, (f"{r['n'] - r['landed']} vehicles did not land (exit "
                              f"{r['exit_code']}{': ' + top if top else ''})")
    rates = r["rates_hz"]
    if len(rates) < r["n"] or not all(abs(x - rate_hz) <= 0.02 * rate_hz for x in rates):
        return False, False, f"setpoint rates {min(rates, default=math.nan):.1f}.." \
                             f"{max(rates, default=math.nan):.1f} Hz"
    rtf = farm_rtf(r)
    if not rtf >= FARM_RTF_MIN:
        # every vehicle landed at 50 Hz of its own time, but that time ran slow: the
        # client was not asked for 50 Hz of wall time, and the farm is the limit
        return False, False, (f"the mocks held a real-time factor of {rtf:.2f} (< "
                              f"{FARM_RTF_MIN:g}; their clock gave way "
                              f"{sum(r['farm'].get('gave_way', []))} times): the farm, not "
                              "the client, is the limit here")
    p99 = r["latency"].get("p99_ms", math.nan)
    if not p99 < P99_MAX_MS:
        return True, False, f"p99 {p99:.2f} ms"
    return True, True, ""


def _farm_cpu(farm: dict[str, Any]) -> str:
    """The farms' CPU, per core they ran on."""
    shares = farm.get("cpu_shares") or [farm.get("cpu_share", math.nan)]
    cores = (SIM_CORE, FLY_CORE)
    return " + ".join(f"{100 * x:.0f} % of core {cores[j]}" for j, x in enumerate(shares))


def echo_floor(seconds: float = 10.0, period_s: float = 0.02) -> np.ndarray:
    """Round trips (ms) of a 60-byte datagram to a trivial UDP echo process pinned to the
    fly's core (nice -10, as ``ibsmc-fly`` runs) from this process, timed as the relay
    times ``ibsmc-fly`` (wall clock before sendto, kernel timestamp of the answer): the
    latency floor of this machine, what the wire figure would be with no client at all."""
    echo = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    echo.bind(("127.0.0.1", 0))
    pid = os.fork()
    if pid == 0:                                # the echo: nothing but recvfrom/sendto
        try:
            if (os.cpu_count() or 1) > FLY_CORE:
                os.sched_setaffinity(0, {FLY_CORE})
            with contextlib.suppress(OSError):
                os.nice(FLY_NICE)
            while True:
                data, addr = echo.recvfrom(128)
                if data == b"stop":
                    break
                echo.sendto(data, addr)
        finally:
            os._exit(0)
    out: list[float] = []
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind(("127.0.0.1", 0))
        probe.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        probe.settimeout(1.0)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            t0 = time.time()
            probe.sendto(b"x" * 60, echo.getsockname())
            with contextlib.suppress(TimeoutError):
                _, cmsgs, _, _ = probe.recvmsg(128, socket.CMSG_SPACE(16))
                for level, kind, raw in cmsgs:
                    if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                        sec, nsec = struct.unpack("qq", raw[:16])
                        out.append((sec + nsec * 1e-9 - t0) * 1e3)
            time.sleep(period_s)
    finally:
        probe.sendto(b"stop", echo.getsockname())
        os.waitpid(pid, 0)
        probe.close()
        echo.close()
    return np.array(out)


def run(quick: bool = False, sizes: list[int] | None = None, log: Any = None,
        fifo: int | None = FLY_FIFO, farms: int | None = None,
        hold_s: float | None = None) -> list[Row]:
    """The fleet section; ``hold_s`` each vehicle's hover hold (None: 5 s quick, else
    10 s). ``farms`` (None: 2 when the client has its core at SCHED_FIFO,
    else 1): the mock processes, see :func:`fly_fleet`; one farm on core 1 fell behind
    real time at 30 vehicles (0.94x) while the client used 39 % of core 0."""
    if farms is None:
        farms = 2 if fifo is not None else 1
    if (os.cpu_count() or 1) < 2 or not hasattr(os, "sched_setaffinity"):
        return [missing(SECTION, "largest fleet at 50 Hz, p99 < 5 ms", "vehicles",
                        "needs two cores and sched_setaffinity (Linux)")]
    sizes = sizes or ([2, 10] if quick else [1, 2, 5, 10, 15, 20, 25, 30, 40])
    hold = hold_s if hold_s is not None else (5.0 if quick else 10.0)
    rows: list[Row] = []
    best, tried = 0, []
    farm_limit = ""             # the farm, not the client, ended the sizes (why)
    progress = Progress(len(sizes), "fleet bench")     # stderr: one line, or every tenth
    for n in sizes:
        tried.append(n)
        try:
            for attempt in (1, 2):      # a host stall can spoil one run's tail: one retry
                r = fly_fleet(n, hold_s=hold, fifo=fifo, farms=farms)
                holds, passes, why = verdict(r)
                if passes:
                    break
                if log is not None and attempt == 1:
                    log(f"fleet of {n}: failed ({why}), flying it once more")
        except (RuntimeError, OSError) as exc:
            rows.append(missing(SECTION, f"fleet of {n}", "ms", str(exc)[:120]))
            break
        gave_way = sum(r["farm"].get("gave_way", []))
        wire = r["wire_ms"]
        lat = r["latency"]
        cpu = r["cpu_airborne"]
        rates = r["rates_hz"]
        detail = (f"p99 {lat.get('p99_ms', math.nan):.2f}, worst {lat.get('max_ms', math.nan):.1f}"
                  f" ms; wire median {np.median(wire) if wire.size else math.nan:.2f}, p99 "
                  f"{np.percentile(wire, 99) if wire.size else math.nan:.1f} ms; period median "
                  f"{r['period'].get('median_ms', math.nan):.2f} ms; rate "
                  f"{min(rates, default=math.nan):.1f}..{max(rates, default=math.nan):.1f} Hz; "
                  f"CPU {100 * float(np.median(cpu)) if cpu else math.nan:.0f} % of core 0, "
                  f"{r['rss_mb']:.0f} MB; mocks {_farm_cpu(r['farm'])}, real-time factor "
                  f"{farm_rtf(r):.2f} (clock gave way "
                  f"{gave_way} times)"
                  + ("" if passes else f"; FAILS: {why}")
                  + ("; 2nd try" if attempt == 2 else ""))
        if log is not None:
            log(f"fleet of {n}: {'pass' if passes else 'FAIL'}: {detail}")
        progress.step(f"fleet of {n}: {'pass' if passes else 'FAIL'}")
        stats = [lat.get(k, math.nan) for k in ("median_ms", "p25_ms", "p75_ms")]
        rows.append(Row(SECTION, f"fleet of {n}: telemetry->setpoint latency", stats[0],
                        stats[1], stats[2], "IQR", "ms", int(lat.get("n", 0)), detail,
                        "p99 < 5", passes))
        if passes:
            best = n
        else:
            if not farm_rtf(r) >= FARM_RTF_MIN:
                farm_limit = f"real-time factor {farm_rtf(r):.2f} at {n}"
            break
    progress.close()
    # the client alone: the same flights fed canned telemetry at 50 Hz in one process
    # pinned as the client is, no mocks: which side limits the fleet
    client_best, last_why = 0, ""
    for n in ([10, 30] if quick else [10, 20, 30, 40]):
        c = client_alone(n, 5.0 if quick else 10.0, fifo)
        if not c:
            break
        ok = c["p99_ms"] < P99_MAX_MS and c["min_rate_hz"] >= 0.98 * 50.0
        rows.append(row(SECTION, f"client alone (canned telemetry, no mocks): fleet of {n}",
                        [c["median_ms"]], "ms", spread="min-max", goal="p99 < 5",
                        check=_verdict(ok), detail=(
                            f"p99 {c['p99_ms']:.2f} ms; CPU {100 * c['cpu_share']:.0f} % of "
                            f"core 0 ({100 * c['cpu_share'] / n:.1f} % per vehicle); slowest "
                            f"vehicle {c['min_rate_hz']:.1f} Hz")))
        if ok:
            client_best = n
        else:
            last_why = f"p99 {c['p99_ms']:.1f} ms, slowest {c['min_rate_hz']:.0f} Hz"
            break
    if farm_limit:
        side = f"the mocks ({farm_limit}" + (
            f"; the client alone holds {client_best})" if client_best else ")")
    elif best == tried[-1]:
        side = (f"neither at the sizes tried (every one passed; the client alone holds "
                f"{client_best})")
    elif client_best > best:
        side = "the mocks (the client alone holds more)"
    elif client_best or last_why:
        side = "the client" + (f" ({last_why})" if last_why else "")
    else:
        side = "not known (the client alone was not measured)"
    floor = echo_floor(3.0 if quick else 10.0)
    rows.append(row(SECTION, "floor: UDP echo on core 0, same path (no client)", floor, "ms",
                    detail=f"p99 {np.percentile(floor, 99):.1f}, worst {floor.max():.1f} ms: "
                           "this machine's scheduling" if floor.size else ""))
    rows.insert(0, Row(SECTION, "largest fleet at 50 Hz with p99 < 5 ms, one core", best, best,
                       best, "-", "vehicles", 1, f"sizes tried {', '.join(map(str, tried))}; "
                       f"the client alone holds {client_best}: limited by {side}",
                       ">= 10", best >= 10))
    return rows


# -------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.bench_fleet")
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("farm", help="N real-time mocks in this process")
    f.add_argument("--n", type=int, required=True)
    f.add_argument("--base", type=int, default=BASE_INSTANCE)
    f.add_argument("--remote-ports", required=True)
    f.add_argument("--speed", type=float, default=1.0)
    f.add_argument("--out", type=Path, required=True)
    r = sub.add_parser("relay", help="forward and time mock <-> ibsmc-fly")
    r.add_argument("--pairs", required=True, help="mockport:flyport,...")
    r.add_argument("--out", type=Path, required=True)
    s = sub.add_parser("run", help="fly fleets of these sizes and print the rows")
    s.add_argument("--sizes", default="2,10")
    s.add_argument("--hold", type=float, default=None, metavar="S",
                   help="each vehicle's hover hold, s (default 10)")
    s.add_argument("--farms", type=int, default=None, choices=(1, 2),
                   help="mock processes: 1 on core 1, or 2, one on each core (default 2: "
                        "the client runs at SCHED_FIFO)")
    args = p.parse_args(argv)
    if args.cmd == "farm":
        ports = [int(x) for x in args.remote_ports.split(",")]
        out = asyncio.run(_farm(args.n, args.base, ports, args.speed))
        args.out.write_text(json.dumps(out))
        return 0
    if args.cmd == "relay":
        pairs = [tuple(int(x) for x in pr.split(":")) for pr in args.pairs.split(",")]
        _relay(pairs, args.out)  # type: ignore[arg-type]
        return 0
    from .table import format_table

    with contextlib.suppress(KeyboardInterrupt):
        print(format_table(run(sizes=[int(x) for x in args.sizes.split(",")],
                               log=lambda t: print(t, file=sys.stderr), farms=args.farms,
                               hold_s=args.hold)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
