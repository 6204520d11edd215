# Table 1's parameters on an X frame, like the paper's real Tarot FY450 (Table 3).
# This is the mock autopilot's default airframe.
type: airframe
version: 1
name: table1-x
geometry: x                       # X frame, PX4 quad-X motor order (SPEC 9)
mass_kg: 0.5                      # m, Table 1
arm_length_m: 0.2                 # d, Table 1 (centre to rotor axis)
inertia_kg_m2: [2.35e-3, 2.35e-3, 5.26e-2]   # Ix, Iy, Iz, Table 1
gravity_m_s2: 9.81                # g, Table 1
thrust_coeff_n_s2: 6.13e-5        # kt, Table 1 (N s^2)
drag_coeff_n_m_s2: 2.5e-6         # kd, Table 1 (N m s^2)
rotor_speed_min_rad_s: 0.0        # rad/s
rotor_speed_max_rad_s: 200.02     # rad/s; chosen so thrust-to-weight = 2.0 (not in the paper)
translational_drag_n_s_m: [0.0, 0.0, 0.0]   # k1..k3 (N s/m), eq 10
rotational_drag_n_m_s: [0.0, 0.0, 0.0]      # k4..k6 (N m s), eq 18
rotor_inertia_kg_m2: 0.0          # Ir (kg m^2), eq 17
motor_time_constant_s: 0.02       # s; first-order motor lag in the mock (a 920 KV motor, assumed)
