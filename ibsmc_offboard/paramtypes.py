"""The parameter sets as values: airframe and IB-SMC gains, frozen and validated on
construction, with no file reading. The loaders (:mod:`ibsmc_offboard.params`) build them
from YAML; the pure core (``control/``, ``model/``) imports them from here, so it imports no
module that reads files (``tests/unit/test_architecture.py`` checks it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

Vec3 = tuple[float, float, float]
Geometry = Literal["plus", "x"]
SatMode = Literal["axis", "norm"]


@dataclass(frozen=True)
class Airframe:
    """The quadrotor's physical parameters (docs/math.md §2; paper Table 1), SI units."""

    name: str
    geometry: Geometry
    mass_kg: float
    arm_length_m: float
    inertia_kg_m2: Vec3
    gravity_m_s2: float
    thrust_coeff_n_s2: float          # kt, eq 4
    drag_coeff_n_m_s2: float          # kd, eq 4
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    translational_drag_n_s_m: Vec3 = (0.0, 0.0, 0.0)   # k1..k3, eq 10
    rotational_drag_n_m_s: Vec3 = (0.0, 0.0, 0.0)      # k4..k6, eq 18
    rotor_inertia_kg_m2: float = 0.0                   # Ir, eq 17
    motor_time_constant_s: float = 0.0                 # first-order rotor lag (mock only)

    def __post_init__(self) -> None:
        if self.geometry not in ("plus", "x"):
            raise ValueError(f"geometry must be 'plus' or 'x', got {self.geometry!r}")
        positive = {"mass_kg": self.mass_kg, "arm_length_m": self.arm_length_m,
                    "gravity_m_s2": self.gravity_m_s2,
                    "thrust_coeff_n_s2": self.thrust_coeff_n_s2,
                    "drag_coeff_n_m_s2": self.drag_coeff_n_m_s2,
                    "rotor_speed_max_rad_s": self.rotor_speed_max_rad_s}
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if any(not (math.isfinite(i) and i > 0) for i in self.inertia_kg_m2):
            raise ValueError("inertia_kg_m2 must hold three values > 0")
        if not 0 <= self.rotor_speed_min_rad_s < self.rotor_speed_max_rad_s:
            raise ValueError("rotor_speed_min_rad_s must be >= 0 and below the maximum")
        if self.thrust_to_weight <= 1.0:
            raise ValueError(f"rotor_speed_max_rad_s gives thrust-to-weight "
                             f"{self.thrust_to_weight:.2f}: the vehicle cannot hover")

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.thrust_coeff_n_s2 * self.rotor_speed_max_rad_s**2

    @property
    def thrust_to_weight(self) -> float:
        return self.max_thrust_n / self.weight_n

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        return math.sqrt(self.weight_n / (4.0 * self.thrust_coeff_n_s2))

    @property
    def hover_thrust_norm(self) -> float:
        """Collective thrust at hover as a fraction of the maximum (PX4's MPC_THR_HOVER)."""
        return self.weight_n / self.max_thrust_n


@dataclass(frozen=True)
class LoopGains:
    """Diagonal IB-SMC gains of one loop (docs/math.md §4-5; paper Table 2)."""

    A: Vec3        # backstepping gain A1 / A2
    J: Vec3        # integral gain J1 / J2
    Q: Vec3        # sliding reaching gain Q1 / Q2
    eps: Vec3      # switching gain eps1 / eps2
    delta: float   # boundary-layer width Delta of sat (eq 41)
    sat_mode: SatMode = "axis"
    textbook_cross_term: bool = False   # add +e3 to alpha (docs/math.md §4 note); off as printed

    def __post_init__(self) -> None:
        for name in ("A", "J", "Q", "eps"):
            values = getattr(self, name)
            if len(values) != 3 or any(not (math.isfinite(v) and v >= 0) for v in values):
                raise ValueError(f"{name} must hold three values >= 0")
        if not (math.isfinite(self.delta) and self.delta > 0):
            raise ValueError("delta must be > 0")
        if self.sat_mode not in ("axis", "norm"):
            raise ValueError("sat_mode must be 'axis' or 'norm'")


@dataclass(frozen=True)
class Gains:
    """Both loops' gains: translational (position, eq 52) and rotational (attitude, eq 40)."""

    name: str
    translational: LoopGains
    rotational: LoopGains
    notes: dict[str, str] = field(default_factory=dict)
    #: the longest loop delay (s: from a position sample to its setpoint taking effect,
    #: vehicle time) these gains are designed to fly with: the modelled delay plus the
    #: delay margin (docs/flight_gains.md). None: not stated, not checked.
    loop_delay_max_s: float | None = None
