"""The shape of the code, checked: what the package does at import time."""

from __future__ import annotations

import os
import subprocess
import sys


def test_importing_the_package_sets_no_environment_variable() -> None:
    """No module changes the process environment when imported (MAVLINK20 in particular:
    the codec imports ``pymavlink.dialects.v20.common`` itself)."""
    code = ("import importlib, os, pkgutil\n"
            "before = dict(os.environ)\n"
            "import ibsmc_offboard, sitl_mock\n"
            "for pkg in (ibsmc_offboard, sitl_mock):\n"
            "    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
            "        if not m.name.endswith('__main__'):  # that one runs the mock\n"
            "            importlib.import_module(m.name)\n"
            "changed = sorted(k for k in set(before) | set(os.environ)\n"
            "                 if before.get(k) != os.environ.get(k))\n"
            "print(changed)\n")
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
