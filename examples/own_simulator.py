"""The IB-SMC translational law and the allocation inside your own simulator loop.

State and reference in (PX4's NED frame), attitude quaternion and thrust out. Here the
"simulator" is the project's own plant with an ideal attitude (the commanded attitude is
applied at once), to keep the example short; replace it with yours.
"""

import numpy as np

from ibsmc_offboard import frames
from ibsmc_offboard.control.allocation import allocate_ned
from ibsmc_offboard.control.ibsmc import TranslationalState, translational_law
from ibsmc_offboard.params import CONFIG_DIR, load_airframe, load_gains

airframe = load_airframe(CONFIG_DIR / "airframe_x.yaml")
gains = load_gains(CONFIG_DIR / "gains_flight.yaml").translational
m, g = airframe.mass_kg, airframe.gravity_m_s2

dt = 0.02                                    # 50 Hz control
p, v = np.zeros(3), np.zeros(3)              # NED, m and m/s
R = np.eye(3)                                # body FRD -> NED
ctrl = TranslationalState.zero()             # the integral chi, explicit state
p_d = np.array([1.0, 2.0, -3.0])             # hold a point 3 m up, 1 m N, 2 m E

for _ in range(int(20.0 / dt)):
    out = translational_law(gains, ctrl, p_d, np.zeros(3), np.zeros(3), p, v, dt)
    cmd = allocate_ned(out.alpha4, 0.0, R, m, g, hover_thrust_norm=0.5,
                       tilt_max_rad=np.radians(35.0))
    ctrl = out.next_state()
    # cmd.q_d (w, x, y, z) and cmd.thrust_norm are what SET_ATTITUDE_TARGET carries.
    R = frames.quat_to_matrix(cmd.q_d)       # ideal attitude loop
    a = np.array([0.0, 0.0, g]) - cmd.thrust_n / m * R[:, 2]
    v = v + a * dt
    p = p + v * dt

print("position error after 20 s (m):", np.round(p_d - p, 4))
print("last setpoint: q =", np.round(cmd.q_d, 4), "thrust_norm =", round(cmd.thrust_norm, 4))
