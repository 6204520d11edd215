# IB-SMC gains for a slow radio link: 20-150 ms one way (reliability.md 4.1, SiK/RFD900
# TDM bursts), i.e. up to 300 ms between a position sample and its setpoint taking
# effect. The flight gains (gains_flight.yaml, delay margin 153 ms) go unstable there: on
# the mock with --link latency=20ms,jitter=130ms,loss=5% the stadium saturates 80 % of
# the time and ends in the 5 m tracking-error Hold (docs/reliability_results.md).
# Same law and method as docs/flight_gains.md (bench/flight_gains.py's cascade model),
# with 300 ms of modelled latency: per axis, the stiffest set with phase margin >= 30 deg,
# gain margin >= 2, Ms <= 2.5 and a further delay margin >= 100 ms.
# xy: crossover 1.56 rad/s, PM 30 deg, GM 2.04, DM 338 ms, Ms 2.49;
# z:  crossover 2.18 rad/s, PM 32 deg, GM 2.00, DM 255 ms, Ms 2.42.
type: gains
version: 1
name: radio-300ms
# the longest loop delay these gains fly with (sample to setpoint taking effect):
# 300 ms modelled latency + 255 ms delay margin (z; xy 338 ms); ibsmc-fly measures it before OFFBOARD
loop_delay_max_s: 0.55            # s
translational:                    # position loop, eqs 43-53, NED axes [north, east, down]
  A: [0.375, 0.375, 0.75]         # A2 (1/s)
  J: [0.3, 0.3, 0.3]              # J2 (1/s), integral pole
  Q: [0.4, 0.4, 0.6]              # Q2 (1/s), reaching gain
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
