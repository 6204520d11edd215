# IB-SMC gains for flight behind PX4's attitude controller (ibsmc-fly's default).
# Same law as Table 2 (eqs 43-53); only the numbers differ. Inside the boundary layer
# the law places the closed-loop poles at -A, -J, -(Q + eps/delta) (bench/flight_gains.py),
# so Table 2 asks for a -50 rad/s pole that PX4's ~6.5 rad/s attitude loop cannot follow.
# Chosen by `python -m bench.flight_gains analyse --grid` (cascade model: attitude P 6.5,
# rate loop 76 rad/s identified on the mock, motor lag 20 ms, 50 Hz zero-order hold +
# 20 ms latency): per axis, the stiffest set (largest position gain) with delay margin
# >= 150 ms (a radio link's latency, or a mock running 20x faster than real time on a
# busy machine), gain margin >= 2, phase margin >= 30 deg and peak sensitivity <= 2.5; checked against the mock with
# `python -m bench.flight_gains sweep` (docs/flight_gains.md).
type: gains
version: 1
name: flight-px4-cascade
# the longest loop delay these gains fly with (sample to setpoint taking effect):
# 20 ms modelled latency + 153 ms delay margin (xy; z 154 ms); ibsmc-fly measures it before OFFBOARD
loop_delay_max_s: 0.17            # s
translational:                    # position loop, eqs 43-53, NED axes [north, east, down]
  A: [2.25, 2.25, 2.75]           # A2 (1/s); horizontal limited by the attitude loop
  J: [0.3, 0.3, 0.5]              # J2 (1/s), integral pole
  Q: [1.0, 1.0, 2.5]              # Q2 (1/s), reaching gain
  eps: [0.5, 0.5, 0.5]            # eps2 (m/s^2), switching gain
  delta: 1.0                      # Delta (m/s), boundary layer of sat (eq 41)
  sat_mode: axis                  # per-axis sat (SPEC 5)
rotational:                       # attitude loop: flown by PX4, kept at Table 2 (unused)
  A: 1.5                          # A1 (1/s), Table 2
  J: 3.0                          # J1 (1/s), Table 2
  Q: 5.0                          # Q1 (1/s), Table 2
  eps: 10.0                       # eps1 (rad/s^2), Table 2
  delta: 5.0                      # Delta (rad/s), Table 2
  sat_mode: axis
