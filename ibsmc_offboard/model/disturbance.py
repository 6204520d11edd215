"""The paper's force and torque disturbances (docs/math.md §6; paper section 4.1).

    d1 = 0.25 [1 1 1]^T + U(-0.05, 0.05)^3  N     for 0 <= t < 5 s   (world frame)
    d2 = 0.1  [1 1 1]^T + U(-0.05, 0.05)^3  N m   for 5 <= t < 10 s  (body frame)

zero otherwise. The uniform part is drawn afresh at every call from the generator passed
in (never the global one), so a simulation that calls ``force``/``torque`` once per step
redraws the noise every step and is reproducible for a seed.

The paper states the vectors in its z-up frames. With ``frame="ned"`` the same physical
disturbance is returned in NED/FRD, taking the paper's x as north (and forward): z-up
(x, y, z) maps to (x, -y, -z), a half turn about x.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .mixer import check_frame

FloatArray = NDArray[np.float64]

D1_STATIC_N = 0.25          # section 4.1, d1,static per axis
D2_STATIC_N_M = 0.1         # section 4.1, d2,static per axis
NOISE_HALF_WIDTH = 0.05     # section 4.1, U(-0.05, 0.05) per axis, both disturbances
D1_WINDOW_S = (0.0, 5.0)    # section 4.1, force disturbance for 0 <= t < 5 s
D2_WINDOW_S = (5.0, 10.0)   # section 4.1, torque disturbance for 5 <= t < 10 s


class PaperDisturbance:
    """docs/math.md §6 disturbances; ``force(t)`` world frame N, ``torque(t)`` body frame N m."""

    def __init__(self, rng: np.random.Generator, frame: str = "zup", scale: float = 1.0
                 ) -> None:
        check_frame(frame)
        self._rng = rng
        self._flip = np.array([1.0, -1.0, -1.0]) if frame == "ned" else np.ones(3)
        self.scale = float(scale)
        self.frame = frame

    def _draw(self, static: float) -> FloatArray:
        noise = self._rng.uniform(-NOISE_HALF_WIDTH, NOISE_HALF_WIDTH, 3)
        out: FloatArray = self.scale * (static + noise) * self._flip
        return out

    def force(self, t: float) -> FloatArray:
        """d1(t), N, world frame (a fresh noise sample inside the window)."""
        if D1_WINDOW_S[0] <= t < D1_WINDOW_S[1]:
            return self._draw(D1_STATIC_N)
        return np.zeros(3)

    def torque(self, t: float) -> FloatArray:
        """d2(t), N m, body frame (a fresh noise sample inside the window)."""
        if D2_WINDOW_S[0] <= t < D2_WINDOW_S[1]:
            return self._draw(D2_STATIC_N_M)
        return np.zeros(3)


class NoDisturbance:
    """The same interface, always zero."""

    def force(self, t: float) -> FloatArray:
        return np.zeros(3)

    def torque(self, t: float) -> FloatArray:
        return np.zeros(3)
