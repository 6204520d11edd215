"""Ground-truth CSV (``ibsmc-sim --truth FILE --truth-rate HZ``), columns per docs/contracts.md.

``time_s`` is vehicle time since boot (the clock of ``time_boot_ms``). Position and
velocity are the plant's, NED about the home point given to the mock, ground at z = 0
(not about EKF2's origin, which sits where the first GPS fix put it); ``q`` body FRD ->
NED; body rates FRD; the four actual rotor speeds; ``mode`` PX4's name of the active mode
(e.g. ``OFFBOARD``, ``AUTO.LOITER``); ``armed`` 0/1. Flushed about once a second.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

if TYPE_CHECKING:
    from .vehicle import Vehicle

COLUMNS = ("time_s", "north_m", "east_m", "down_m", "vn_m_s", "ve_m_s", "vd_m_s",
           "q_w", "q_x", "q_y", "q_z", "p_rad_s", "q_rad_s", "r_rad_s",
           "rotor0_rad_s", "rotor1_rad_s", "rotor2_rad_s", "rotor3_rad_s", "mode", "armed")


class TruthWriter:
    def __init__(self, path: Path, rate_hz: float) -> None:
        self.path = path
        self.period = 1.0 / rate_hz
        self.next_t = 0.0
        self._f: TextIO = open(path, "w", encoding="utf-8", newline="")  # noqa: SIM115
        self._f.write(",".join(COLUMNS) + "\n")
        self._last_flush = time.monotonic()
        self.rows = 0

    def write(self, v: Vehicle) -> None:
        s = v.world.state
        p, vel, q, w, r = (s.p.tolist(), s.v.tolist(), s.q.tolist(), s.w.tolist(),
                           s.rotor.tolist())
        self._f.write(
            f"{v.t:.4f},{p[0]:.5f},{p[1]:.5f},{p[2]:.5f},{vel[0]:.5f},{vel[1]:.5f},"
            f"{vel[2]:.5f},{q[0]:.7f},{q[1]:.7f},{q[2]:.7f},{q[3]:.7f},{w[0]:.6f},"
            f"{w[1]:.6f},{w[2]:.6f},{r[0]:.3f},{r[1]:.3f},{r[2]:.3f},{r[3]:.3f},"
            f"{v.commander.nav_state.px4_name},{int(v.commander.armed)}\n")
        self.rows += 1
        self.next_t += self.period
        if self.next_t <= v.t:
            self.next_t = v.t + self.period
        now = time.monotonic()
        if now - self._last_flush > 1.0:
            self._f.flush()
            self._last_flush = now

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()
