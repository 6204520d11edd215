# The square of the paper's simulation (Tsai et al. 2021, section 4.1; SPEC 6), made a
# mission a real vehicle can fly. The paper's reference visits, in its x, y (m),
# (0,0) -> (3,4) -> (0,8) -> (-3,4) -> (0,0), one 5 m leg every 2 s (2.5 m/s), after a
# 5 m climb in 2 s from its start at z = -5 to its z = 0 plane.
# Frame mapping (stated, as the paper's frame is z-up): paper x -> north, paper y -> east,
# and the paper's z = 0 plane -> 5 m above the local origin (its z = -5 start -> the
# ground). x north with y east and z up is a mirror of the paper's right-handed frame:
# the square's shape and leg lengths are kept, its turning sense seen from above is
# reversed. Unlike the paper's reference (velocity jumps at every corner) this one is
# smooth: corners are blended within blend_radius_m, with jerk-limited speed changes.
type: mission                      # (file kind) checked on load
version: 1                         # (schema version) checked on load
name: paper_square                 # (text) shown in logs and the dry-run summary
description: paper section 4.1 square, x->north y->east, lifted to 5 m   # (text)
speed_m_s: 2.5                     # m/s, the paper's reference speed (5 m per 2 s)
blend_radius_m: 1.0                # m, corners may be cut at most this far from a waypoint
yaw_mode: fixed                    # (fixed | track | waypoint) the paper holds yaw at 0
yaw_deg: 0.0                       # deg clockwise from north, the fixed yaw
takeoff:                           # (section) vertical climb from where the vehicle sits
  height_m: 5.0                    # m above the local origin, the lifted z = 0 plane
  climb_speed_m_s: 2.5             # m/s, the paper's climb (5 m in 2 s)
  hold_s: 1.0                      # s, hover at the takeoff height before the first leg
land:                              # (section) vertical descent after the last waypoint
  descent_speed_m_s: 0.7           # m/s, PX4's MPC_LAND_SPEED default
limits:                            # (section) what the flight must keep
  max_speed_m_s: 5.0               # m/s, largest leg speed accepted (PX4 MPC_XY_CRUISE)
  max_climb_m_s: 3.0               # m/s, PX4's MPC_Z_VEL_MAX_UP default
  max_descent_m_s: 1.5             # m/s, PX4's MPC_Z_VEL_MAX_DN default
  max_accel_m_s2: 3.0              # m/s^2, PX4's MPC_ACC_HOR default
  max_jerk_m_s3: 4.0               # m/s^3, PX4's MPC_JERK_AUTO default
  max_tilt_deg: 30.0               # deg, largest tilt the reference may need
  max_yaw_rate_deg_s: 45.0         # deg/s, largest yaw rate of the reference
  geofence_radius_m: 20.0          # m, horizontal distance from the local origin
  max_height_m: 10.0               # m above the local origin
  min_height_m: 2.0                # m above the local origin, lowest waypoint accepted
waypoints:                         # (list) flown in order; local NED about the origin
  - name: P1                       # (text) the paper's P1 = (0, 0, 0), reached at t = 2 s
    north_m: 0.0                   # m, paper x
    east_m: 0.0                    # m, paper y
    height_m: 5.0                  # m above the local origin (paper z = 0)
  - name: P2                       # (text) the paper's P2 = (3, 4, 0), t = 4 s
    north_m: 3.0                   # m, paper x
    east_m: 4.0                    # m, paper y
    height_m: 5.0                  # m above the local origin
  - name: P3                       # (text) the paper's P3 = (0, 8, 0), t = 6 s
    north_m: 0.0                   # m, paper x
    east_m: 8.0                    # m, paper y
    height_m: 5.0                  # m above the local origin
  - name: P4                       # (text) the paper's P4 = (-3, 4, 0) (printed without its minus), t = 8 s
    north_m: -3.0                  # m, paper x
    east_m: 4.0                    # m, paper y
    height_m: 5.0                  # m above the local origin
  - name: P5                       # (text) the paper's P5 = (0, 0, 0), t = 10 s
    north_m: 0.0                   # m, paper x
    east_m: 0.0                    # m, paper y
    height_m: 5.0                  # m above the local origin
    hold_s: 1.0                    # s, hover before the descent
