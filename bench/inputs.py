"""Hostile inputs against every command, as a user types them: how many end clean.

    python -m bench.inputs            every case as a real process; prints the counts,
                                      the slowest refusals and any case that was not clean

"Clean" is what the project promises for a bad input: exit code 2, exactly one line on
stderr, no traceback, within 20 s (no hang). The cases are the classes of issue 13: bad
URLs, numbers out of range, NaN, infinities and over-long integers in every numeric
option, outputs that cannot be written (``/dev/full``, a folder), inputs that are not
regular files (``/dev/zero``, a FIFO, a folder), over-size files, hostile YAML (an
alias bomb, 50,000-deep nesting, duplicate keys, 400-digit integers, 1e-300 speeds,
1e+300 holds, 1e-300 jerk), unknown parameters. Figures for the README.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
HOVER = str(ROOT / "missions" / "hover.yaml")
GAINS = (ROOT / "configs" / "gains_flight.yaml").read_text()
AIRFRAME = (ROOT / "configs" / "airframe_x.yaml").read_text()
MISSION = (ROOT / "missions" / "hover.yaml").read_text()


def _files(d: Path) -> dict[str, str]:
    def w(name: str, text: str) -> str:
        (d / name).write_text(text)
        return str(d / name)

    bomb = "type: mission\nversion: 1\na: &a [1,1,1,1,1,1,1,1,1]\n" + "".join(
        f"{c}: &{c} [{','.join(['*' + p] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi",
                                                                  strict=True))
    big = d / "big.yaml"
    with open(big, "wb") as f:
        f.write(MISSION.encode())
        f.write(b"#" * (50 << 20))
    os.mkfifo(d / "fifo")
    return {
        "bomb": w("bomb.yaml", bomb),
        "deep": w("deep.yaml", "type: mission\nversion: 1\nx: " + "[" * 50_000
                  + "]" * 50_000 + "\n"),
        "dup_gains": w("dup_gains.yaml", GAINS + "name: again\n"),
        "dup_airframe": w("dup_airframe.yaml", AIRFRAME + "mass_kg: 0.6\n"),
        "dup_mission": w("dup_mission.yaml", MISSION + "name: again\n"),
        "int400": w("int400.yaml", MISSION.replace("north_m: 0.0", "north_m: " + "9" * 400)),
        "tiny_speed": w("tiny_speed.yaml", MISSION.replace("climb_speed_m_s: 1.0",
                                                           "climb_speed_m_s: 1.0e-300")),
        "huge_hold": w("huge_hold.yaml", MISSION.replace("hold_s: 3.0", "hold_s: 1.0e+300")),
        "tiny_jerk": w("tiny_jerk.yaml", MISSION.replace("max_jerk_m_s3: 4.0",
                                                         "max_jerk_m_s3: 1.0e-300")),
        "huge_mass": w("huge_mass.yaml", AIRFRAME.replace("mass_kg: 0.5", "mass_kg: 1e+300")),
        "big": str(big), "fifo": str(d / "fifo"), "dir": str(d),
        "key": w("key", "ab" * 32 + "\n"),
    }


def cases(f: dict[str, str]) -> list[tuple[str, list[str]]]:
    fly = [HOVER, "--timeout", "1"]
    sim = ["--duration", "0.01", "--no-gcs", "--offboard-port", "0"]
    gcs = ["--timeout", "1", "--duration", "0.01"]
    out: list[tuple[str, list[str]]] = []
    for url in ("tcp://a..b:1", "udp://:99999", "udpout://:0", "tcp://host:-1", "bogus://x",
                "serial:///dev/null:1e400", "udp://[::1:14540", "udpout://" + "a" * 300 + ":1"):
        out += [("ibsmc-fly", [*fly, "--connect", url]), ("ibsmc-gcs", [*gcs, "--connect", url])]
        out.append(("keytool", ["provision", f["key"], "--connect", url, "--timeout", "1"]))
    for bad in ("nan", "inf", "-inf", "1e999", "9" * 400, "-1", "0"):
        for opt in ("--rate", "--telemetry-timeout", "--timeout", "--max-error",
                    "--battery-min"):
            if not (bad == "0" and opt == "--battery-min"):
                out.append(("ibsmc-fly", [*fly, opt, bad]))
        for opt in ("--control-rate", "--physics-rate", "--yaw", "--gust", "--truth-rate",
                    "--gps-rate", "--duration", "--speed"):
            if bad != "0" or opt in ("--control-rate", "--physics-rate", "--truth-rate",
                                     "--gps-rate"):
                if bad == "-1" and opt == "--yaw":
                    continue
                out.append(("ibsmc-sim", [*sim, opt, bad]))
        for opt in ("--record-rate", "--refresh", "--stale", "--battery-warn"):
            if not (bad == "0" and opt == "--battery-warn"):
                out.append(("ibsmc-gcs", [*gcs, opt, bad]))
        out.append(("ibsmc-replicate", ["--control-rate", bad, "--no-figures"]))
        out.append(("ibsmc-replicate", ["--duration", bad, "--no-figures"]))
        out.append(("ibsmc-sim", [*sim, "--param", f"COM_OF_LOSS_T={bad}"]
                    if bad not in ("0",) else [*sim, "--param", "NO_SUCH=1"]))
    for opt, val in (("--nice", "99999999999999999999"), ("--laps", "0"),
                     ("--system-id", "999"), ("--link-baud", "1e99")):
        out.append(("ibsmc-fly", [*fly, opt, val]))
    for opt in ("--tcp", "--gcs-remote-port", "--offboard-port", "--control-port"):
        out += [("ibsmc-sim", [*sim, opt, "99999"]), ("ibsmc-sim", [*sim, opt, "-1"])]
    out += [("ibsmc-sim", [*sim, "--seed", "9" * 30]), ("ibsmc-sim", [*sim, "--instance", "999"]),
            ("ibsmc-replicate", ["--seed", "-1"]), ("ibsmc-replicate", ["--physics-substeps", "0"]),
            ("ibsmc-report", ["--dpi", "9" * 30, f["bomb"]]), ("ibsmc-report", ["--dpi", "0",
                                                                                 f["bomb"]])]
    for path in ("/dev/full", f["dir"], f["key"] + "/x"):     # a file as a folder
        out += [("ibsmc-fly", [*fly, "--log", f"{path}"]),
                ("ibsmc-fly", [*fly, "--summary-json", path]),
                ("ibsmc-sim", [*sim, "--truth", path]),
                ("ibsmc-gcs", [*gcs, "--record", path]), ("ibsmc-gcs", [*gcs, "--log", path])]
    out += [("ibsmc-report", [f["bomb"], "--out", "/dev/full/r"]),
            ("ibsmc-replicate", ["--out", "/dev/full", "--duration", "0.01"]),
            ("keytool", ["gen", f["key"] + "/key"])]
    for src in ("/dev/zero", f["fifo"], f["dir"], f["big"], "/nonexistent.yaml"):
        out += [("ibsmc-fly", [src, "--timeout", "1"]), ("ibsmc-fly", [*fly, "--gains", src]),
                ("ibsmc-fly", [*fly, "--airframe", src]),
                ("ibsmc-fly", [*fly, "--signing-key", src]),
                ("ibsmc-sim", [*sim, "--config", src]),
                ("ibsmc-gcs", [*gcs, "--signing-key", src]),
                ("ibsmc-gcs", [*gcs, "--setup-signing", src]),
                ("ibsmc-report", [src, "--out", f["dir"] + "/r"]),
                ("ibsmc-replicate", ["--airframe", src]), ("ibsmc-replicate", ["--gains", src]),
                ("keytool", ["fingerprint", src])]
    # the mock's --signing-key names where a provisioned key goes: a missing file is
    # signing off (documented), not a bad input; a device, FIFO, folder or 50 MB file is
    for src in ("/dev/zero", f["fifo"], f["dir"], f["big"]):
        out.append(("ibsmc-sim", [*sim, "--signing-key", src]))
    for name in ("bomb", "deep", "dup_mission", "int400", "tiny_speed", "huge_hold", "tiny_jerk"):
        out += [("ibsmc-fly", [f[name], "--timeout", "1"]),
                ("ibsmc-fly", [f[name], "--dry-run", "--origin", "24.97,121.19,30"])]
    for name in ("bomb", "deep", "dup_airframe", "huge_mass"):
        out += [("ibsmc-sim", [*sim, "--config", f[name]]),
                ("ibsmc-replicate", ["--airframe", f[name]])]
    out += [("ibsmc-fly", [*fly, "--gains", f["dup_gains"]]),
            ("ibsmc-replicate", ["--gains", f["dup_gains"]]),
            ("ibsmc-report", [f["deep"], "--out", f["dir"] + "/r"])]
    return out


def _argv(cmd: str) -> list[str]:
    if cmd == "keytool":
        return [sys.executable, "-m", "ibsmc_offboard.cli.keytool"]
    return [str(BIN / cmd)]


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        f = _files(Path(tmp))
        all_cases = cases(f)
        bad: list[str] = []
        slow: list[tuple[float, str]] = []
        per_cmd: dict[str, list[int]] = {}
        for cmd, args in all_cases:
            t0 = time.monotonic()
            try:
                r = subprocess.run([*_argv(cmd), *args], capture_output=True, text=True,
                                   timeout=20, cwd=ROOT)
                code, err = r.returncode, r.stderr
            except subprocess.TimeoutExpired:
                code, err = -1, "HANG (20 s)"
            dt = time.monotonic() - t0
            lines = [ln for ln in err.splitlines() if ln.strip()]
            ok = code == 2 and len(lines) == 1 and "Traceback" not in err
            tally = per_cmd.setdefault(cmd, [0, 0])
            tally[0] += 1
            tally[1] += ok
            slow.append((dt, f"{cmd} {' '.join(a[:40] for a in args)}"))
            if not ok:
                bad.append(f"{cmd} {args}: exit {code}: {err.strip()[-300:]}")
    clean = sum(c for _, c in per_cmd.values())
    print(f"hostile inputs: {clean} of {len(all_cases)} clean (exit 2, one line, no "
          "traceback, no hang)")
    for cmd, (n, c) in sorted(per_cmd.items()):
        print(f"  {cmd:16s} {c:4d} of {n:4d}")
    slow.sort(reverse=True)
    print("slowest refusals (wall s, process start included):")
    for dt, what in slow[:5]:
        print(f"  {dt:6.2f}  {what[:110]}")
    for b in bad:
        print(f"NOT CLEAN: {b}")
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main())
