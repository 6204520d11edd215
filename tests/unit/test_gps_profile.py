"""The mock's GPS error profiles (sitl_mock/sensors.py): ``sitl`` is PX4 SITL's simulated
GPS (SensorGpsSim: ~2.5 cm horizontal, ~3.7 cm vertical, 0.46 s correlation), ``m8n`` a
NEO-M8N's metre-level drift; ibsmc-sim defaults to ``sitl``."""

from __future__ import annotations

import math
import statistics

import numpy as np

from ibsmc_offboard.geodesy import project
from sitl_mock.cli import build_parser, config_from_args
from sitl_mock.sensors import Sensors
from sitl_mock.world import NoiseStreams

HOME = (24.9683056, 121.1903333, 30.0)


def errors(profile: str, n: int = 3000) -> tuple[list[float], list[float]]:
    s = Sensors(*HOME, NoiseStreams(3), gps_profile=profile)
    horiz, vert = [], []
    for k in range(n):
        fix = s._gps(3.0 + 0.1 * k, (0.0, 0.0, -2.0), (0.0, 0.0, 0.0))
        dn, de = project(fix.lat_deg, fix.lon_deg, HOME[0], HOME[1])
        horiz.append(dn)
        vert.append(fix.alt_m - (HOME[2] + 2.0))
    return horiz, vert


def test_sitl_profile_is_px4_sensor_gps_sims_centimetres() -> None:
    h, v = errors("sitl")
    # SensorGpsSim: 0.8 * 0.02 / sqrt(1 - 0.76^2) = 0.0246 m; vertical x1.5
    assert 0.018 < statistics.pstdev(h) < 0.032
    assert 0.027 < statistics.pstdev(v) < 0.048
    lag = float(np.corrcoef(h[:-1], h[1:])[0, 1])      # 10 Hz fixes, 0.46 s correlation
    assert abs(lag - math.exp(-0.1 / 0.4556)) < 0.06


def test_m8n_profile_drifts_by_the_metre() -> None:
    h, _ = errors("m8n")
    assert statistics.pstdev(h) > 0.3


def test_ibsmc_sim_defaults_to_the_sitl_profile() -> None:
    cfg = config_from_args(build_parser().parse_args([]))
    assert cfg.gps_noise and cfg.gps_profile == "sitl"
    cfg = config_from_args(build_parser().parse_args(["--gps-noise", "on"]))
    assert cfg.gps_noise and cfg.gps_profile == "m8n"
    assert not config_from_args(build_parser().parse_args(["--gps-noise", "off"])).gps_noise
