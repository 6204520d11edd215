"""Ground-truth CSV (``ibsmc-sim --truth FILE --truth-rate HZ``), columns per docs/contracts.md.

``time_s`` is vehicle time since boot (the clock of ``time_boot_ms``). Position and
velocity are the plant's, NED about the home point given to the mock, ground at z = 0
(not about EKF2's origin, which sits where the first GPS fix put it); ``q`` body FRD ->
NED; body rates FRD; the four actual rotor speeds; ``mode`` PX4's name of the active mode
(e.g. ``OFFBOARD``, ``AUTO.LOITER``); ``armed`` 0/1. Flushed about once a second, whole
rows only.

A full disk never stops the simulation: the file keeps every row written before the
failing write (cut back to a whole row, :class:`ibsmc_offboard.fileio.LineFile`), the mock
says so once on stderr, stops writing the truth and flies on; its closing line says how
many rows were kept and how many lost, and it exits 6.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from ibsmc_offboard.fileio import LineFile

if TYPE_CHECKING:
    from .vehicle import Vehicle

COLUMNS = ("time_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
           "q_w", "q_x", "q_y", "q_z", "p_rad_s", "q_rad_s", "r_rad_s",
           "rotor0_rad_s", "rotor1_rad_s", "rotor2_rad_s", "rotor3_rad_s", "mode", "armed")


class TruthWriter:
    def __init__(self, path: Path, rate_hz: float, err: TextIO | None = None) -> None:
        self.path = path
        self.period = 1.0 / rate_hz
        self.next_t = 0.0
        self._err = err
        self._file = LineFile(path, on_error=self._failed)
        self._file.add(",".join(COLUMNS))
        self._file.flush()
        self._last_flush = time.monotonic()
        self.rows = 0

    @property
    def error(self) -> OSError | None:
        return self._file.error

    def _failed(self, exc: OSError) -> None:
        print(f"ibsmc-sim: warning: --truth {self.path} cannot be written "
              f"({exc.strerror or exc}): the ground truth stops after "
              f"{max(0, self._file.lines_kept - 1)} rows (vehicle time {self._t_kept():.2f} "
              "s); the simulation goes on", file=self._err or sys.stderr, flush=True)

    def _t_kept(self) -> float:
        """Vehicle time of the last row kept (0 if none)."""
        try:
            return float((self._file.last_kept or "").split(",", 1)[0])
        except ValueError:          # the header
            return 0.0

    def write(self, v: Vehicle) -> None:
        x, r = v.world.x, v.world.rotor_speeds
        self._file.add(
            f"{v.t:.4f},{x[0]:.5f},{x[1]:.5f},{x[2]:.5f},{x[3]:.5f},{x[4]:.5f},"
            f"{x[5]:.5f},{x[6]:.7f},{x[7]:.7f},{x[8]:.7f},{x[9]:.7f},{x[10]:.6f},"
            f"{x[11]:.6f},{x[12]:.6f},{r[0]:.3f},{r[1]:.3f},{r[2]:.3f},{r[3]:.3f},"
            f"{v.commander.nav_state.px4_name},{int(v.commander.armed)}")
        self.rows += 1
        self.next_t += self.period
        if self.next_t <= v.t:
            self.next_t = v.t + self.period
        now = time.monotonic()
        if now - self._last_flush > 1.0:
            self._file.flush()
            self._last_flush = now

    def incomplete(self) -> str | None:
        """None if every row reached the file, else what to say about it."""
        if self._file.error is None:
            return None
        why = self._file.error.strerror or self._file.error
        return (f"--truth {self.path} incomplete ({why}): "
                f"{max(0, self._file.lines_kept - 1)} rows kept, "
                f"{self._file.lines_lost} lost")

    def close(self) -> None:
        self._file.close()
