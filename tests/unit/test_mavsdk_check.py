"""ibsmc-gcs needs MAVSDK-Python 4.x: with a 3.x ``mavsdk`` (no ``Mavsdk``) it says so in
one line (exit 2), never an ImportError traceback."""

from __future__ import annotations

import sys
import types

import pytest

from ibsmc_offboard.cli.gcs import check_mavsdk
from ibsmc_offboard.errors import UsageError


def test_native_mavsdk_passes() -> None:
    check_mavsdk()


def test_a_grpc_mavsdk_is_one_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    old = types.ModuleType("mavsdk")
    old.System = object  # type: ignore[attr-defined]  # what mavsdk 3.x exports
    monkeypatch.setitem(sys.modules, "mavsdk", old)
    with pytest.raises(UsageError, match=r"needs mavsdk 4.x.*pip install 'mavsdk>=4.1,<5'"):
        check_mavsdk()
