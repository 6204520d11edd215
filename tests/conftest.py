"""Set-up shared by the whole suite.

pymavlink's ``mavutil`` picks its dialect module (``pymavlink.dialects.v10`` or ``v20``)
from the ``MAVLINK20`` environment variable when it is first imported
(``mavutil.set_dialect``). The tests' mavutil clients speak MAVLink 2, as PX4 does, so the
test process sets it here, before any test module imports mavutil. The package itself
neither reads nor sets it: ``ibsmc_offboard.mavlink.codec`` imports
``pymavlink.dialects.v20.common`` directly.

The suite is laid out as the code is (tests/README.md): ``unit/`` (pure parts, no socket),
``property/`` (hypothesis properties of the mathematics), ``integration/`` (one part over
real sockets or one real mock process with a library client), ``e2e/`` (real processes:
``ibsmc-fly`` against the mock, the fleet, the installed wheel). The rigs they share live
here in ``tests/`` (on the path by pyproject's ``pythonpath``).
"""

import os

os.environ.setdefault("MAVLINK20", "1")

from collections.abc import Iterator  # noqa: E402
from contextlib import ExitStack  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import pytest  # noqa: E402
from _mockproc import MockProc, StartMock, mock_process  # noqa: E402


@pytest.fixture
def start_mock(tmp_path: Path) -> Iterator[StartMock]:
    """The mock fixture: ``start_mock(instance, speed, *args, **options)`` runs
    ``python -m sitl_mock`` on free ports (tests/_mockproc.py's :func:`mock_process`, the
    suite's one launcher, which the flight and reliability rigs use too) for the rest of
    the test; every mock it started is stopped, in reverse order, when the test ends."""
    with ExitStack() as stack:
        def start(instance: int, speed: float, *args: str, **options: Any) -> MockProc:
            return stack.enter_context(mock_process(tmp_path, instance, speed, *args,
                                                    **options))
        yield start
