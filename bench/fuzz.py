"""Fuzzing and signing figures (docs/reliability.md A1-A5, B2, B5): ``python -m bench.fuzz``.

1. **The mock's ports during a flight**: every corpus of ``tests/fuzz_corpora.py``
   (``--frames`` per corpus, default 10,000) sent to the mock's offboard and GCS ports
   from a foreign address while ``ibsmc-fly`` flies a long hover; per corpus the frames
   sent and how many the vehicle acted on (its own per-sender counters: commands
   accepted, setpoints used, parameters or keys changed; goal 0).
2. **ibsmc-fly's link during a flight**: the client-bound corpora injected into the
   vehicle -> ibsmc-fly stream by a proxy (from the vehicle's address, as a corrupted
   radio link delivers them); the flight must land normally, and every frame ibsmc-fly
   sends is decoded and checked (non-finite values: goal 0).
3. **Signing**: a signing-required mock gets ``--frames`` unsigned frames of each of
   COMMAND_LONG, COMMAND_INT, SET_MODE, SET_POSITION_TARGET_LOCAL_NED, SETUP_SIGNING and
   PARAM_SET (accepted: goal 0); then one forged frame with timestamp 2^48-1 on a genuine
   sender's stream followed by 100 genuine frames (accepted: goal 100 of 100).

4. **Properties** (``--minutes M``): every input surface of ``tests/fuzz_surfaces.py`` and
   ``tests/fuzz_links.py`` (mission, gains, airframe, flight-log and ULog files, key
   files, URLs, every CLI option, hostile MAVLink frames into ibsmc-fly's state and into
   the mock, the setpoint envelope) under the suite's own hypothesis properties, in turn,
   for M minutes; per surface the inputs tried, accepted and refused (each refusal one
   line) and the failures (a traceback, a second line, a setpoint or state from bad
   data), with the first falsifying input. With ``--minutes`` only this part runs unless
   ``--only`` names others.

Mock instances 37-39 and free ports. Prints a table; ``--json FILE`` writes the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from _relrig import (  # noqa: E402
    LOCAL,
    FuzzProxy,
    RawClient,
    fly_hover,
    free_udp_port,
    rel_mock,
    send_datagrams,
)
from flight_rig import finish  # noqa: E402
from fuzz_corpora import CORPORA, corpus  # noqa: E402

from ibsmc_offboard.mavlink.codec import MavCodec, crc_extra_of  # noqa: E402
from ibsmc_offboard.mavlink.signing import (  # noqa: E402
    MAX_TIMESTAMP,
    SigningConfig,
    sign_frame,
    write_signing_key,
)

SPEED = 5.0


def _acted(status: dict[str, Any], sysid: int) -> int:
    by = dict(status["acted"].get(str(sysid), {}))
    by.pop("forwarded", None)
    return sum(by.values())


def fuzz_mock(tmp: Path, n: int, rate_hz: float) -> dict[str, Any]:
    hold = max(20.0, 1.2 * len(CORPORA) * n / rate_hz * SPEED + 10.0)
    corpora = [corpus(name, n, vehicle_sysid=38, seed=21, fuzz_sysid=60 + i)
               for i, name in enumerate(CORPORA)]         # built first (see fuzz_client)
    with rel_mock(tmp, 37, SPEED, "--seed", "5", gcs=True) as mock:
        assert mock.sysid == 38
        fly = fly_hover(tmp, mock.client_port, hold_s=hold)
        mock.ctl.wait(lambda s: s["mode"] == "OFFBOARD" and s["armed"] and not s["landed"],
                      timeout_s=60, what="airborne")
        before = mock.ctl.status()
        rows: list[dict[str, Any]] = []
        assert mock.gcs_port is not None          # started with its GCS link
        targets = [(LOCAL, mock.offboard_port), (LOCAL, mock.gcs_port)]
        t0 = time.monotonic()
        for i, name in enumerate(CORPORA):
            sent = send_datagrams(corpora[i], targets, rate_hz=rate_hz)
            rows.append({"corpus": name, "frames": sent, "sysid": 60 + i})
        wall = time.monotonic() - t0
        during = mock.ctl.status()
        rc, out, err = finish(fly, 60 + 3 * hold)
        after = mock.ctl.status()
    for r in rows:
        r["acted_on"] = _acted(after, r["sysid"])
    others = {k: v for k, v in after["acted"].items()
              if k != "255" and not 60 <= int(k) < 60 + len(CORPORA)}
    return {"rows": rows, "fuzz_wall_s": wall, "flight_exit": rc,
            "flight_reason": out.strip().splitlines()[-1] if out.strip() else err[-300:],
            "handler_errors": after["stats"]["handler_errors"],
            "decode_errors": sum(lk["decode_errors"] for lk in after["links"].values()),
            "rejected_setpoints": after["stats"]["rejected_setpoints"]
            - before["stats"]["rejected_setpoints"],
            "mode_during": during["mode"], "other_senders_acted": others,
            "failsafes": [e for e in after["nav_events"] if e["failsafe"]]}


def fuzz_client(tmp: Path, n: int, rate_hz: float) -> dict[str, Any]:
    # the proxy injects as telemetry flows (about 1,000-1,500 datagrams a second)
    hold = max(20.0, 1.3 * len(CORPORA) * n / 1000.0 * SPEED + 10.0)
    rows = []
    # built before the flight: building them takes the GIL for seconds, which would
    # stall the proxy's thread and so delay the vehicle's telemetry (not what is tested)
    sysid = 39          # mock instance 38
    corpora = {name: corpus(name, n, vehicle_sysid=sysid, toward="client", seed=22)
               for name in CORPORA}
    with rel_mock(tmp, 38, SPEED, "--seed", "6") as mock:
        assert mock.sysid == sysid
        fport = free_udp_port()
        with FuzzProxy(mock.client_port, fport) as px:
            fly = fly_hover(tmp, fport, hold_s=hold, name="fly_client")
            mock.ctl.wait(lambda s: s["mode"] == "OFFBOARD" and s["armed"]
                          and not s["landed"], timeout_s=60, what="airborne")
            for name in CORPORA:
                px.inject(corpora[name])
                t_end = time.monotonic() + 10 + n / 500.0
                while px.pending and time.monotonic() < t_end and fly.poll() is None:
                    time.sleep(0.01)
                rows.append({"corpus": name, "frames": n})
            rc, out, err = finish(fly, 60 + 3 * hold)
            summary_path = tmp / "fly_client.json"
            summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
            return {"rows": rows, "injected": px.injected, "flight_exit": rc,
                    "flight_reason": summary.get("reason", err[-300:]),
                    "frames_out": px.out_frames, "non_finite_out": px.out_non_finite,
                    "out_types": px.out_types, "link": summary.get("link", {}),
                    "setpoints_refused": summary.get("setpoints_refused")}


def signing(tmp: Path, n: int) -> dict[str, Any]:
    key = bytes(range(7, 39))
    key_path = tmp / "bench.key"
    if not key_path.exists():
        write_signing_key(key_path, key)
    with rel_mock(tmp, 39, 5.0, "--signing-key", str(key_path)) as mock:
        good = RawClient(mock.client_port, (LOCAL, mock.offboard_port), sysid=203, key=key,
                         link_id=7)
        try:
            good.wait(lambda m: m.get_type() == "HEARTBEAT", what="heartbeat")
            bad = MavCodec(201, 190)
            m = bad.mav
            kinds = {
                "COMMAND_LONG": lambda i: m.command_long_encode(mock.sysid, 1, 400, 0, 1, 0, 0,
                                                                0, 0, 0, 0),
                "COMMAND_INT": lambda i: m.command_int_encode(mock.sysid, 1, 0, 176, 0, 0, 1,
                                                              4, 3, 0, 0, 0, 0.0),
                "SET_MODE": lambda i: m.set_mode_encode(mock.sysid, 1, (4 << 16) | (6 << 24)),
                "SET_POSITION_TARGET_LOCAL_NED": lambda i: (
                    m.set_position_target_local_ned_encode(i, mock.sysid, 1, 1, 2552, 0.0,
                                                           0.0, -2.0, 0, 0, 0, 0, 0, 0,
                                                           0.0, 0.0)),
                "SETUP_SIGNING": lambda i: m.setup_signing_encode(mock.sysid, 1,
                                                                  [i % 256] * 32, 1),
                "PARAM_SET": lambda i: m.param_set_encode(mock.sysid, 1, b"COM_OF_LOSS_T",
                                                          float(i % 50 + 2), 9),
            }
            frames = [bad.encode(build(i)) for i in range(n) for build in kinds.values()]
            before = mock.ctl.status()["links"]["offboard"]["codec"]["rejected_unsigned"]
            batch = b""
            sent = 0
            for f in frames:
                if len(batch) + len(f) > 1400:
                    good.send_bytes(batch)
                    batch = b""
                    sent += 1
                    if sent % 5 == 0:
                        time.sleep(0.002)
                batch += f
            good.send_bytes(batch)
            # until the count stops growing (a datagram the kernel drops is lost in transit)
            last, still = -1, 0
            while still < 5:
                time.sleep(0.2)
                st = mock.ctl.status()
                now = st["links"]["offboard"]["codec"]["rejected_unsigned"]
                still = still + 1 if now == last else 0
                last = now
            rejected = last - before
            accepted_unsigned = _acted(st, 201)
            # B5: forged far-future timestamp on our stream, then 100 genuine frames
            base = _acted(st, 203)
            unsigned = MavCodec(203, 190).encode(good.mav.command_long_encode(
                mock.sysid, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
            good.send_bytes(sign_frame(bytes(32), unsigned, 7, MAX_TIMESTAMP, crc_extra_of(76)))
            for _ in range(100):
                good.send(good.mav.command_long_encode(mock.sysid, 1, 512, 0, 148, 0, 0, 0, 0,
                                                       0, 0))
                time.sleep(0.002)
            try:
                st = mock.ctl.wait(lambda s: _acted(s, 203) - base >= 100, timeout_s=10,
                                   what="100 genuine frames")
            except AssertionError:
                st = mock.ctl.status()
            genuine_ok = _acted(st, 203) - base
        finally:
            good.close()
    return {"unsigned_sent": len(frames), "unsigned_rejected": rejected,
            "unsigned_lost_in_transit": len(frames) - rejected - accepted_unsigned,
            "unsigned_accepted": accepted_unsigned, "per_kind": n,
            "forged_then_genuine_accepted": genuine_ok}


def codec_forgery() -> dict[str, Any]:
    """The codec-level B5 check: ours accepts all 100 genuine frames, pymavlink does not."""
    from pymavlink.dialects.v20 import common as pm

    key = bytes(range(1, 33))
    tx = MavCodec(1, 1, signing=SigningConfig(key, link_id=0))
    rx = MavCodec(2, 1, signing=SigningConfig(key, require=True))
    unsigned = MavCodec(1, 1).encode(tx.mav.heartbeat_encode(2, 12, 0, 0, 4))
    forged = sign_frame(b"\x00" * 32, unsigned, 0, MAX_TIMESTAMP, crc_extra_of(0))
    genuine = [tx.encode(tx.mav.command_long_encode(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
               for _ in range(100)]
    rx.decode(forged)
    ours = sum(len(rx.decode(f)) for f in genuine)
    mav = pm.MAVLink(None, srcSystem=2, srcComponent=1)
    mav.robust_parsing = True
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = False
    mav.parse_buffer(forged)
    theirs = sum(1 for f in genuine for msg in (mav.parse_buffer(f) or [])
                 if msg.get_type() == "COMMAND_LONG")
    return {"ours_accepted": ours, "pymavlink_accepted": theirs, "genuine": len(genuine)}


def _run_slice(surface: Any, fig: dict[str, Any], stop: float, rng: Any) -> None:
    """Hypothesis on one surface until ``stop`` (monotonic), in runs of 25 examples each
    with a fresh seed (a run is never cut: hypothesis would take the cut for a failure
    and shrink it); a failure is counted, its first input kept."""
    from hypothesis import HealthCheck, Verbosity, given, seed, settings

    while time.monotonic() < stop:
        @seed(rng.getrandbits(64))
        @settings(max_examples=25, deadline=None, database=None, verbosity=Verbosity.quiet,
                  suppress_health_check=list(HealthCheck))
        @given(surface.strategy)
        def prop(value: Any) -> None:
            fig["tried"] += 1
            try:
                fig[surface.check(value)] += 1
            except Exception as exc:
                if fig.get("first_input") is None:   # the input and where it broke
                    frames = [f for f in traceback.extract_tb(exc.__traceback__)
                              if "/ibsmc_offboard/" in f.filename
                              or "/sitl_mock/" in f.filename]
                    at = frames[-1] if frames else None
                    fig["first_input"] = repr(value)[:600]
                    fig["first_at"] = (f"{Path(at.filename).name}:{at.lineno} {at.name}"
                                       if at is not None else None)
                raise

        try:
            prop()
        except Exception as exc:        # a property broke (the input shrunk by hypothesis)
            fig["failures"] += 1
            if fig["first_failure"] is None:
                subs = getattr(exc, "exceptions", None) or [exc]
                fig["first_failure"] = " | ".join(
                    " ".join(f"{type(e).__name__}: {e}".split())[:400] for e in subs)


def properties(minutes: float, *, slice_s: float = 10.0, seed: int = 26
               ) -> dict[str, dict[str, Any]]:
    """The surfaces' properties in turn, ``slice_s`` each, for ``minutes``."""
    import random

    from fuzz_surfaces import all_surfaces

    surfaces = all_surfaces()
    out: dict[str, dict[str, Any]] = {
        s.name: {"tried": 0, "accepted": 0, "refused": 0, "failures": 0,
                 "first_failure": None, "seconds": 0.0} for s in surfaces}
    rng = random.Random(seed)
    end = time.monotonic() + 60.0 * minutes
    while time.monotonic() < end:
        for surface in surfaces:
            now = time.monotonic()
            if now >= end:
                break
            _run_slice(surface, out[surface.name], min(end, now + slice_s), rng)
            out[surface.name]["seconds"] += time.monotonic() - now
    return out


def print_properties(res: dict[str, dict[str, Any]], minutes: float) -> None:
    print(f"\n4. Properties for {minutes:g} min (tests/fuzz_surfaces.py, tests/fuzz_links.py)")
    print(f"   {'surface':14s} {'tried':>9s} {'accepted':>9s} {'refused':>9s} "
          f"{'failures':>9s} {'s':>6s}")
    for name, f in res.items():
        print(f"   {name:14s} {f['tried']:9d} {f['accepted']:9d} {f['refused']:9d} "
              f"{f['failures']:9d} {f['seconds']:6.0f}")
    total = sum(f["tried"] for f in res.values())
    bad = sum(f["failures"] for f in res.values())
    print(f"   all surfaces: {total} inputs tried, {bad} failures")
    for name, f in res.items():
        if f["first_failure"]:
            print(f"   {name}: first failure: {f['first_failure']}"
                  + (f" (at {f['first_at']})" if f.get("first_at") else ""))
            if f.get("first_input"):
                print(f"   {name}: its input: {f['first_input']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10_000, help="frames per corpus / kind")
    ap.add_argument("--rate", type=float, default=2000.0, help="fuzz datagrams per second")
    ap.add_argument("--json", type=Path, help="write the figures to this file")
    ap.add_argument("--only", choices=("mock", "client", "signing", "props"),
                    action="append")
    ap.add_argument("--minutes", type=float, default=None,
                    help="run the input surfaces' properties for this long (part 4)")
    ap.add_argument("--keep", type=Path, help="keep the logs in this directory")
    args = ap.parse_args(argv)
    parts = args.only or (["props"] if args.minutes else ["mock", "client", "signing"])
    figures: dict[str, Any] = {"frames_per_corpus": args.frames}
    if "props" in parts:
        minutes = args.minutes if args.minutes else 1.0
        res = properties(minutes)
        figures["properties"] = {"minutes": minutes, "surfaces": res}
        print_properties(res, minutes)
    with tempfile.TemporaryDirectory(prefix="bench-fuzz-") as d:
        tmp = Path(d) if args.keep is None else args.keep
        tmp.mkdir(parents=True, exist_ok=True)
        if "mock" in parts:
            r = fuzz_mock(tmp, args.frames, args.rate)
            figures["mock"] = r
            print(f"\n1. The mock's offboard and GCS ports, during an ibsmc-fly hover "
                  f"({r['fuzz_wall_s']:.0f} s of fuzzing, flight exit {r['flight_exit']}: "
                  f"{r['flight_reason']})")
            print(f"   {'corpus':14s} {'frames':>8s} {'acted on':>9s}")
            for row in r["rows"]:
                print(f"   {row['corpus']:14s} {row['frames']:8d} {row['acted_on']:9d}")
            print(f"   handler errors {r['handler_errors']}, decode errors "
                  f"{r['decode_errors']}, setpoints refused {r['rejected_setpoints']}, "
                  f"failsafes {len(r['failsafes'])}, others acted {r['other_senders_acted']}")
        if "client" in parts:
            r = fuzz_client(tmp, args.frames, args.rate)
            figures["client"] = r
            print(f"\n2. ibsmc-fly's link (injected from the vehicle's address): "
                  f"{r['injected']} datagrams, flight exit {r['flight_exit']} "
                  f"({r['flight_reason']})")
            print(f"   frames ibsmc-fly sent {r['frames_out']}, non-finite "
                  f"{r['non_finite_out']}, setpoints refused {r['setpoints_refused']}")
            link = r["link"]
            keys = [k for k in link if k.startswith("telemetry_")]
            print("   " + ", ".join(f"{k} {link[k]}" for k in keys))
        if "signing" in parts:
            r = signing(tmp, args.frames)
            f = codec_forgery()
            figures["signing"] = r
            figures["codec_forgery"] = f
            print(f"\n3. Signing required: {r['unsigned_sent']} unsigned frames "
                  f"({r['per_kind']} each of 6 kinds): rejected {r['unsigned_rejected']}, "
                  f"accepted {r['unsigned_accepted']}, lost in transit "
                  f"{r['unsigned_lost_in_transit']}")
            print(f"   forged ts 2^48-1 then 100 genuine: the mock accepted "
                  f"{r['forged_then_genuine_accepted']} of 100; codec {f['ours_accepted']} of "
                  f"{f['genuine']} (pymavlink 2.4.x: {f['pymavlink_accepted']})")
    if args.json is not None:
        args.json.write_text(json.dumps(figures, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
