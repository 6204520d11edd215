"""The key tool's command line (the keys themselves: :mod:`ibsmc_offboard.mavlink.keytool`).

    python -m ibsmc_offboard.cli.keytool gen FILE
    python -m ibsmc_offboard.cli.keytool fingerprint FILE
    python -m ibsmc_offboard.cli.keytool provision FILE --connect udpout://127.0.0.1:18570
        [--current-key OLD] [--target-system N] [--timeout 10]
    python -m ibsmc_offboard.cli.keytool disable --current-key OLD --connect URL

Exit codes: 0 confirmed, 2 usage, 3 no vehicle / no confirmation, 4 the vehicle refused
(its STATUSTEXT is shown).
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Sequence
from pathlib import Path

from ..errors import IbsmcError, LinkError
from ..mavlink.keytool import gen_key, key_fingerprint, provision
from ..mavlink.signing import load_signing_key
from . import OneLineParser, error_exit, integer, number


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="python -m ibsmc_offboard.cli.keytool",
                                description="MAVLink 2 signing keys (the key is never shown)")
    sub = p.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("gen", help="write a new random key (64 hex characters, mode 0600)")
    g.add_argument("file", type=Path)
    f = sub.add_parser("fingerprint", help="show a key file's fingerprint")
    f.add_argument("file", type=Path)
    for name, text in (("provision", "send SETUP_SIGNING with the key in FILE"),
                       ("disable", "turn signing off (signed with --current-key)")):
        s = sub.add_parser(name, help=text)
        if name == "provision":
            s.add_argument("file", type=Path)
        s.add_argument("--connect", required=True, metavar="URL",
                       help="the vehicle's link, e.g. udpout://127.0.0.1:18570")
        s.add_argument("--current-key", type=Path, metavar="FILE", required=name == "disable",
                       help="the vehicle's present key (to sign the change)")
        s.add_argument("--target-system", type=integer("--target-system", 1, 255), metavar="N",
                       help="the vehicle's system id (default: the first autopilot heard)")
        s.add_argument("--timeout", type=number("--timeout", 0.1, 3600.0), default=10.0,
                       metavar="S")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.cmd == "gen":
            print(f"wrote a new signing key to {args.file} (fingerprint {gen_key(args.file)})")
            return 0
        if args.cmd == "fingerprint":
            print(key_fingerprint(load_signing_key(args.file)))
            return 0
        current = load_signing_key(args.current_key) if args.current_key else None
        new = load_signing_key(args.file) if args.cmd == "provision" else None
        outcome = asyncio.run(provision(args.connect, new, current_key=current,
                                        target_system=args.target_system,
                                        timeout_s=args.timeout))
        print(f"{args.cmd}: {outcome.reason}")
        return outcome.exit_code
    except (IbsmcError, LinkError, ValueError, OSError) as exc:
        return error_exit("keytool", exc, sys.stderr)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
