"""A mock PX4 autopilot (v1.14-v1.16 as a MAVLink client sees it) that real clients fly.

``ibsmc-sim`` / ``python -m sitl_mock`` starts one simulated quadrotor: the paper's plant
(``ibsmc_offboard.model``, NED) with a ground, wind and disturbances; GPS, estimator, IMU and
battery stand-ins; PX4's attitude/rate loops and control allocation; PX4's P-PID position
cascade (its own copy, ``position_control``) for its own modes and offboard position setpoints;
Commander's modes, arming checks, offboard rules and failsafes; PX4's streams, parameters
and commands on PX4 SITL's ports (offboard link 14580+i -> 14540+i, GCS link 18570+i ->
14550, system id i+1), optionally TCP and a serial pty, each with a link model.

Modules: ``cli`` (options), ``config`` (SimConfig), ``sim`` (run loop, MAVLink handlers),
``endpoints`` (links), ``streams`` (telemetry), ``linkmodel``, ``params`` (PX4 parameters),
``commander``, ``navigator`` (auto/manual mode setpoints), ``vehicle`` (the loops),
``control`` (attitude, rate, allocation), ``position_control`` and ``px4_math`` (PX4's
position controller and ControlMath), ``px4_defs`` (PX4's modes and wire rules), ``geo``,
``sensors``, ``world``, ``truth`` (ground truth CSV). The mock imports from the client only
the wire package (docs/architecture.md).
"""
