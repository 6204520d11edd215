"""The paper's quadrotor plant (docs/math.md §2): rigid body, rotors, mixer ("+", X), disturbances.

Pure functions of plain data; see docs/contracts.md for the seam.
"""

from .disturbance import NoDisturbance, PaperDisturbance
from .mixer import (
    FRAMES,
    mix,
    mixer_matrix,
    omega_from_omega_sq,
    rotor_layout,
    saturate_rotor_speeds,
    unmix,
    unmix_floats,
)
from .plant import (
    PlantState,
    gyroscopic_torque,
    hover_omega,
    hover_state,
    rk4_step,
    rk4_step_wrench,
    state_derivative,
    thrust_and_torque,
)

__all__ = [
    "FRAMES",
    "NoDisturbance",
    "PaperDisturbance",
    "PlantState",
    "gyroscopic_torque",
    "hover_omega",
    "hover_state",
    "mix",
    "mixer_matrix",
    "omega_from_omega_sq",
    "rk4_step",
    "rk4_step_wrench",
    "rotor_layout",
    "saturate_rotor_speeds",
    "state_derivative",
    "thrust_and_torque",
    "unmix",
    "unmix_floats",
]
