# The paper's experiment (Tsai et al. 2021, section 4.2; SPEC 7): four targets at the
# university stadium, flown P1 -> P2 -> P3 -> P4 -> P1 at a flight height of 5 m.
# Coordinates are the paper's, written as it writes them (degrees, minutes, seconds).
# Heights are above the vehicle's local origin (PX4's first good GPS fix), which for this
# flight is expected at P1, where the paper's vehicle started ("the original position").
# Speeds, accelerations and the blend radius are not in the paper: gentle values chosen
# for a 0.5 kg quadrotor on an M8N GPS, stated here.
type: mission                      # (file kind) checked on load
version: 1                         # (schema version) checked on load
name: stadium                      # (text) shown in logs and the dry-run summary
description: paper section 4.2, P1-P2-P3-P4-P1 at 5 m   # (text) free description
speed_m_s: 2.0                     # m/s, cruise speed of every leg unless a waypoint says
blend_radius_m: 2.0                # m, corners may be cut at most this far from a waypoint
yaw_mode: track                    # (fixed | track | waypoint) nose along each leg
takeoff:                           # (section) vertical climb from where the vehicle sits
  height_m: 5.0                    # m above the local origin; the paper's flight height
  climb_speed_m_s: 1.0             # m/s, climb speed
  hold_s: 2.0                      # s, hover at the takeoff height before the first leg
land:                              # (section) vertical descent after the last waypoint
  descent_speed_m_s: 0.7           # m/s, PX4's MPC_LAND_SPEED default
limits:                            # (section) what the flight must keep
  max_speed_m_s: 5.0               # m/s, largest leg speed accepted (PX4 MPC_XY_CRUISE)
  max_climb_m_s: 2.0               # m/s, largest upward speed
  max_descent_m_s: 1.0             # m/s, largest downward speed
  max_accel_m_s2: 1.5              # m/s^2, largest acceleration of the reference
  max_jerk_m_s3: 2.0               # m/s^3, largest jerk of the reference
  max_tilt_deg: 25.0               # deg, largest tilt the reference may need
  max_yaw_rate_deg_s: 30.0         # deg/s, largest yaw rate of the reference
  geofence_radius_m: 80.0          # m, horizontal distance from the local origin (P3 is ~40 m)
  max_height_m: 15.0               # m above the local origin
  min_height_m: 2.0                # m above the local origin, lowest waypoint accepted
waypoints:                         # (list) flown in order
  - name: P1                       # (text) start point, paper Figure 9
    lat_deg: 24°58'05.9"N          # deg (DMS), latitude, paper section 4.2
    lon_deg: 121°11'25.2"E         # deg (DMS), longitude, paper section 4.2
    height_m: 5.0                  # m above the local origin
  - name: P2                       # (text) ~30.9 m N, 22.4 m W of P1 (SPEC 7)
    lat_deg: 24°58'06.9"N          # deg (DMS), latitude
    lon_deg: 121°11'24.4"E         # deg (DMS), longitude
    height_m: 5.0                  # m above the local origin
  - name: P3                       # (text) ~6.2 m N, 39.2 m W of P1 (SPEC 7)
    lat_deg: 24°58'06.1"N          # deg (DMS), latitude
    lon_deg: 121°11'23.8"E         # deg (DMS), longitude
    height_m: 5.0                  # m above the local origin
  - name: P4                       # (text) ~12.4 m S, 19.6 m W of P1 (SPEC 7)
    lat_deg: 24°58'05.5"N          # deg (DMS), latitude
    lon_deg: 121°11'24.5"E         # deg (DMS), longitude
    height_m: 5.0                  # m above the local origin
  - name: P1_return                # (text) back to P1, where the vehicle lands
    lat_deg: 24°58'05.9"N          # deg (DMS), latitude of P1
    lon_deg: 121°11'25.2"E         # deg (DMS), longitude of P1
    height_m: 5.0                  # m above the local origin
    hold_s: 2.0                    # s, hover over P1 before the descent
