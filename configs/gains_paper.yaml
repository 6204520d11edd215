# The paper's IB-SMC gains (Tsai et al. 2021, Table 2), used by the replication.
type: gains
version: 1
name: paper-table2
translational:                    # position loop, eqs 43-53
  A: 9.0                          # A2 (1/s), Table 2
  J: 0.9                          # J2 (1/s), Table 2
  Q: 50.0                         # Q2 (1/s), Table 2
  eps: 2.0                        # eps2 (m/s^2), Table 2
  delta: 5.0                      # Delta (m/s), Table 2, boundary layer of sat (eq 41)
  sat_mode: axis                  # per-axis sat (SPEC 5)
rotational:                       # attitude loop, eqs 31-42
  A: 1.5                          # A1 (1/s), Table 2
  J: 3.0                          # J1 (1/s), Table 2
  Q: 5.0                          # Q1 (1/s), Table 2
  eps: 10.0                       # eps1 (rad/s^2), Table 2
  delta: 5.0                      # Delta (rad/s), Table 2
  sat_mode: axis
