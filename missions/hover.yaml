# A short hover for tests and first flights: climb to 2 m above where the vehicle sits,
# hold 3 s, land. Local coordinates about the vehicle's local origin.
type: mission                      # (file kind) checked on load
version: 1                         # (schema version) checked on load
name: hover                        # (text) shown in logs and the dry-run summary
description: climb to 2 m, hover 3 s, land   # (text) free description
yaw_mode: track                    # (fixed | track | waypoint) no leg: the yaw is held
takeoff:                           # (section) vertical climb from where the vehicle sits
  height_m: 2.0                    # m above the local origin
  climb_speed_m_s: 1.0             # m/s, climb speed
  hold_s: 0.0                      # s, the waypoint's own hold follows at once
land:                              # (section) vertical descent after the last waypoint
  descent_speed_m_s: 0.7           # m/s, PX4's MPC_LAND_SPEED default
limits:                            # (section) what the flight must keep
  max_accel_m_s2: 2.0              # m/s^2, largest acceleration of the reference
  max_jerk_m_s3: 4.0               # m/s^3, PX4's MPC_JERK_AUTO default
  max_tilt_deg: 20.0               # deg, largest tilt the reference may need
  geofence_radius_m: 10.0          # m, horizontal distance from the local origin
  max_height_m: 5.0                # m above the local origin
  min_height_m: 1.0                # m above the local origin, lowest waypoint accepted
waypoints:                         # (list) flown in order
  - name: HOVER                    # (text) above the origin
    north_m: 0.0                   # m north of the local origin
    east_m: 0.0                    # m east of the local origin
    height_m: 2.0                  # m above the local origin
    hold_s: 3.0                    # s, the hover
