"""Every command, every class of bad input: one line on stderr, exit 2, no traceback.

The classes (issue 13): a bad URL; a number out of its range, NaN or too long to hold;
an output path that cannot be written (``/dev/full``); an input that is not a regular
file (``/dev/zero``, a FIFO); a hostile YAML file (an alias bomb, duplicate keys). Each
case runs the command's ``main`` in this process (an uncaught exception fails the test
with its traceback); a few run the installed console scripts as a user would.

Every case is built so that, were the input wrongly accepted, the command would end
quickly with another exit code (a short ``--timeout`` or ``--duration``), never hang.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import pytest

from ibsmc_offboard.cli import fly, gcs, keytool, replicate, report
from ibsmc_offboard.params import CONFIG_DIR
from sitl_mock import cli as sim

ROOT = Path(__file__).resolve().parents[2]
HOVER = str(ROOT / "missions" / "hover.yaml")
BIN = Path(sys.executable).parent

BOMB = ("type: mission\nversion: 1\na: &a [1,1,1,1,1,1,1,1,1]\nb: &b [*a,*a,*a,*a,*a,*a,*a]\n"
        "c: &c [*b,*b,*b,*b,*b,*b,*b]\nd: [*c,*c,*c,*c,*c,*c,*c]\n")

MAINS: dict[str, tuple[Callable[[Sequence[str]], int], str]] = {
    "ibsmc-fly": (fly.main, "ibsmc-fly"),
    "ibsmc-sim": (sim.main, "ibsmc-sim"),
    "ibsmc-gcs": (gcs.main, "ibsmc-gcs"),
    "ibsmc-report": (report.main, "ibsmc-report"),
    "ibsmc-replicate": (replicate.main, "ibsmc-replicate"),
    "keytool": (keytool.main, "keytool"),   # argparse's lines: "python -m ...keytool ..."
}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("inputs")
    (d / "bomb.yaml").write_text(BOMB)
    gains = (CONFIG_DIR / "gains_flight.yaml").read_text()
    (d / "dup_gains.yaml").write_text(gains + "name: again\n")
    (d / "key").write_text("ab" * 32 + "\n")
    os.mkfifo(d / "fifo")
    return {"bomb": str(d / "bomb.yaml"), "dup_gains": str(d / "dup_gains.yaml"),
            "key": str(d / "key"), "fifo": str(d / "fifo"), "dir": str(d)}


FLY = [HOVER, "--timeout", "0.5"]
SIM = ["--duration", "0.01", "--no-gcs", "--offboard-port", "0"]
GCS = ["--timeout", "0.5", "--duration", "0.01"]

# (command, class, argv); "{name}" is replaced by a file of the fixture
CASES: list[tuple[str, str, list[str]]] = [
    ("ibsmc-fly", "url", [*FLY, "--connect", "tcp://a..b:1"]),
    ("ibsmc-fly", "url", [*FLY, "--connect", "udp://:99999"]),
    ("ibsmc-fly", "range", [*FLY, "--rate", "0"]),
    ("ibsmc-fly", "nan", [*FLY, "--max-error", "nan"]),
    ("ibsmc-fly", "long int", [*FLY, "--nice", "99999999999999999999"]),
    ("ibsmc-fly", "unwritable", [*FLY, "--log", "/dev/full"]),
    ("ibsmc-fly", "unwritable", [*FLY, "--summary-json", "/dev/full"]),
    ("ibsmc-fly", "device", ["/dev/zero", "--timeout", "0.5"]),
    ("ibsmc-fly", "device", [*FLY, "--gains", "/dev/zero"]),
    ("ibsmc-fly", "device", [*FLY, "--signing-key", "/dev/zero"]),
    ("ibsmc-fly", "fifo", [*FLY, "--airframe", "{fifo}"]),
    ("ibsmc-fly", "yaml", ["{bomb}", "--timeout", "0.5"]),
    ("ibsmc-fly", "yaml", [*FLY, "--gains", "{dup_gains}"]),
    ("ibsmc-sim", "url", [*SIM, "--host", "a..b"]),
    ("ibsmc-sim", "url", [*SIM, "--remote-host", "::zz"]),
    ("ibsmc-sim", "range", [*SIM, "--control-rate", "0"]),
    ("ibsmc-sim", "range", [*SIM, "--tcp", "99999"]),
    ("ibsmc-sim", "range", [*SIM, "--gcs-remote-port", "-1"]),
    ("ibsmc-sim", "range", [*SIM, "--param", "COM_OF_LOSS_T=-5"]),
    ("ibsmc-sim", "nan", [*SIM, "--control-rate", "nan"]),
    ("ibsmc-sim", "nan", [*SIM, "--yaw", "nan"]),
    ("ibsmc-sim", "nan", [*SIM, "--gust", "nan"]),
    ("ibsmc-sim", "range", [*SIM, "--mass-scale", "3"]),
    ("ibsmc-sim", "nan", [*SIM, "--mass-scale", "nan"]),
    ("ibsmc-sim", "nan", [*SIM, "--param", "COM_OF_LOSS_T=nan"]),
    ("ibsmc-sim", "long int", [*SIM, "--seed", "9" * 30]),
    ("ibsmc-sim", "unwritable", [*SIM, "--truth", "/dev/full"]),
    ("ibsmc-sim", "device", [*SIM, "--config", "/dev/zero"]),
    ("ibsmc-sim", "device", [*SIM, "--signing-key", "/dev/zero"]),
    ("ibsmc-sim", "yaml", [*SIM, "--config", "{bomb}"]),
    ("ibsmc-gcs", "url", [*GCS, "--connect", "tcp://a..b:1"]),
    ("ibsmc-gcs", "range", [*GCS, "--refresh", "0"]),
    ("ibsmc-gcs", "nan", [*GCS, "--stale", "nan"]),
    ("ibsmc-gcs", "long int", [*GCS, "--battery-warn", "1" * 400]),
    ("ibsmc-gcs", "unwritable", [*GCS, "--record", "/dev/full"]),
    ("ibsmc-gcs", "unwritable", [*GCS, "--log", "/dev/full"]),
    ("ibsmc-gcs", "device", [*GCS, "--signing-key", "/dev/zero"]),
    ("ibsmc-gcs", "device", [*GCS, "--setup-signing", "/dev/zero"]),
    ("ibsmc-report", "device", ["/dev/zero", "--out", "{dir}/r"]),
    ("ibsmc-report", "fifo", ["{fifo}", "--out", "{dir}/r"]),
    ("ibsmc-report", "yaml", ["{bomb}", "--out", "{dir}/r"]),
    ("ibsmc-report", "long int", ["--dpi", "9" * 30, "{bomb}"]),
    ("ibsmc-report", "unwritable", ["{bomb}", "--out", "/dev/full/r"]),
    ("ibsmc-replicate", "range", ["--physics-substeps", "0", "--no-figures"]),
    ("ibsmc-replicate", "range", ["--duration", "1e300", "--no-figures"]),
    ("ibsmc-replicate", "nan", ["--control-rate", "nan", "--no-figures"]),
    ("ibsmc-replicate", "long int", ["--seed", "-1"]),
    ("ibsmc-replicate", "unwritable", ["--out", "/dev/full", "--duration", "0.01"]),
    ("ibsmc-replicate", "device", ["--airframe", "/dev/zero"]),
    ("ibsmc-replicate", "yaml", ["--gains", "{dup_gains}"]),
    ("keytool", "url", ["provision", "{key}", "--connect", "tcp://a..b:1", "--timeout", "0.5"]),
    ("keytool", "range", ["provision", "{key}", "--connect", "udpout://127.0.0.1:9",
                          "--target-system", "999"]),
    ("keytool", "long int", ["provision", "{key}", "--connect", "udpout://127.0.0.1:9",
                             "--target-system", "9" * 30]),
    ("keytool", "nan", ["provision", "{key}", "--connect", "udpout://127.0.0.1:9",
                        "--timeout", "nan"]),
    ("keytool", "device", ["fingerprint", "/dev/zero"]),
    ("keytool", "fifo", ["fingerprint", "{fifo}"]),
    ("keytool", "unwritable", ["gen", "{key}/key"]),           # a file as a folder
]


def _argv(argv: list[str], files: dict[str, str]) -> list[str]:
    return [a.format(**files) for a in argv]


@pytest.mark.parametrize("cmd,kind,argv", CASES,
                         ids=[f"{c}-{k}-{i}" for i, (c, k, _) in enumerate(CASES)])
def test_bad_input_is_one_line_and_exit_2(cmd, kind, argv, files, capsys):
    main, prog = MAINS[cmd]
    try:
        code = main(_argv(argv, files))
    except SystemExit as exc:           # argparse's own exit
        code = exc.code
    captured = capsys.readouterr()
    lines = [ln for ln in captured.err.splitlines() if ln.strip()]
    assert code == 2, (code, captured.err)
    assert len(lines) == 1, captured.err
    assert lines[0].startswith((f"{prog}: ", "python -m ibsmc_offboard.cli.keytool ")), \
        lines[0]
    assert "Traceback" not in captured.err and "Traceback" not in captured.out


def test_every_command_has_every_class_it_can_take():
    have: dict[str, set[str]] = {}
    for cmd, kind, _ in CASES:
        have.setdefault(cmd, set()).add(kind)
    common = {"range", "nan", "long int", "unwritable", "device"}
    for cmd in MAINS:
        # ibsmc-report's one number is an integer (--dpi): no NaN, no range but its own
        expected = common - {"nan", "range"} if cmd == "ibsmc-report" else common
        assert expected <= have[cmd], (cmd, have[cmd])
    assert {"url"} <= have["ibsmc-fly"] & have["ibsmc-gcs"] & have["keytool"] & have["ibsmc-sim"]
    assert "yaml" in have["ibsmc-fly"] and "yaml" in have["ibsmc-sim"]


@pytest.mark.parametrize("script,argv", [
    ("ibsmc-fly", [HOVER, "--connect", "tcp://a..b:1"]),
    ("ibsmc-fly", [HOVER, "--nice", "99999999999999999999"]),
    ("ibsmc-sim", ["--truth", "/dev/full"]),
    ("ibsmc-sim", ["--param", "COM_OF_LOSS_T=nan"]),
    ("ibsmc-gcs", ["--record", "/dev/full"]),
    ("ibsmc-report", ["/dev/zero"]),
    ("ibsmc-replicate", ["--seed", "-1"]),
])
def test_console_scripts_as_a_user_runs_them(script, argv):
    r = subprocess.run([str(BIN / script), *argv], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
