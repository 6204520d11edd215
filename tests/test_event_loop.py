"""``--event-loop``: asyncio by default, uvloop when the extra is installed, one clear
usage error when it is not."""

from __future__ import annotations

import asyncio
import importlib.util
import sys

import pytest

from ibsmc_offboard.cli import run_event_loop
from ibsmc_offboard.cli.fly import main
from ibsmc_offboard.errors import UsageError


async def _loop_name() -> str:
    return type(asyncio.get_running_loop()).__module__


def test_default_is_asyncio() -> None:
    assert run_event_loop(_loop_name()).startswith("asyncio")


@pytest.mark.skipif(importlib.util.find_spec("uvloop") is None, reason="uvloop extra absent")
def test_uvloop_runs_the_coroutine_on_uvloop() -> None:
    assert run_event_loop(_loop_name(), "uvloop").startswith("uvloop")


def test_uvloop_missing_is_a_usage_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "uvloop", None)     # import uvloop -> ImportError
    with pytest.raises(UsageError, match="uvloop extra"):
        run_event_loop(_loop_name(), "uvloop")


def test_cli_refuses_an_unknown_event_loop(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["missions/hover.yaml", "--event-loop", "trio"])
    assert exc.value.code == 2
    assert "--event-loop" in capsys.readouterr().err


def test_cli_refuses_gains_auto_with_px4(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["missions/hover.yaml", "--gains", "auto", "--controller", "px4"]) == 2
    assert "--gains auto" in capsys.readouterr().err
