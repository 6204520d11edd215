# The paper's model parameters (Tsai et al. 2021, Table 1), "+" geometry (eq 7).
type: airframe
version: 1
name: paper-table1
geometry: plus                    # "+" frame: rotor 1 on +x, 2 on -y, 3 on -x, 4 on +y (eq 7)
mass_kg: 0.5                      # m, Table 1
arm_length_m: 0.2                 # d, Table 1
inertia_kg_m2: [2.35e-3, 2.35e-3, 5.26e-2]   # Ix, Iy, Iz, Table 1 (Iz as printed)
gravity_m_s2: 9.81                # g, Table 1
thrust_coeff_n_s2: 6.13e-5        # kt, Table 1 (N s^2)
drag_coeff_n_m_s2: 2.5e-6         # kd, Table 1 (N m s^2)
rotor_speed_min_rad_s: 0.0        # rad/s; the paper gives no figure
rotor_speed_max_rad_s: 200.02     # rad/s; not in the paper: chosen so thrust-to-weight = 2.0
translational_drag_n_s_m: [0.0, 0.0, 0.0]   # k1..k3 (N s/m), eq 10; simplified model: zero
rotational_drag_n_m_s: [0.0, 0.0, 0.0]      # k4..k6 (N m s), eq 18; simplified model: zero
rotor_inertia_kg_m2: 0.0          # Ir (kg m^2), eq 17; not in the paper: zero
motor_time_constant_s: 0.0        # s; the paper's plant has no motor lag
