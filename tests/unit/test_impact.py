"""The impact watch (ibsmc_offboard/impact.py): a sink stopped faster than rotors can stop
it is a fall onto the ground; nothing a flight does on its own trips it."""

from __future__ import annotations

import pytest

from ibsmc_offboard.impact import IMPACT_OF_THRUST, ImpactWatch


def _fly(watch: ImpactWatch, vz: list[float], watching: bool = True,
         dt: float = 0.02) -> list[str]:
    out = []
    for k, v in enumerate(vz):
        why = watch.update(k * dt, v, watching)
        if why is not None:
            out.append(why)
    return out


def test_the_threshold_is_the_rotors_whole_acceleration_times_three() -> None:
    w = ImpactWatch.of(hover_thrust_norm=0.5, thrust_max_norm=1.0)
    assert w.thrust_accel_m_s2 == pytest.approx(19.62)           # 2 g at MPC_THR_MAX
    assert w.threshold_m_s2 == pytest.approx(IMPACT_OF_THRUST * 19.62)


def test_campaign_draw_92s_fall_is_an_impact() -> None:
    """P-PID on draw 92: the estimate's sink 8.78 m/s, then 0.02 m/s one sample later."""
    w = ImpactWatch.of(0.5, 1.0)
    notes = _fly(w, [7.8, 8.0, 8.2, 8.4, 8.6, 8.78, 0.02, 0.02, -0.05])
    assert len(notes) == 1 and notes[0].startswith("impact at t=0.1 s: the vehicle was "
                                                   "sinking at 8.8 m/s"), notes
    assert "438 m/s^2, 22x what its rotors give" in notes[0], notes


def test_a_flights_own_motions_never_trip_it() -> None:
    w = ImpactWatch.of(0.5, 1.0)
    # a 3 m/s sink stopped at full thrust (1 g net up) and a landing's touchdown at
    # MPC_LAND_SPEED (0.7 m/s to 0 in one sample) while watched
    stop = [3.0 - 9.81 * 0.02 * k for k in range(16)]
    assert _fly(w, stop) == []
    assert _fly(ImpactWatch.of(0.5, 1.0), [0.7, 0.7, 0.0, 0.0]) == []
    # a slow sink stopped at once (under IMPACT_SINK_M_S)
    assert _fly(ImpactWatch.of(0.5, 1.0), [0.9, 0.0]) == []
    # a 1.5 m/s descent sampled at 250 Hz with a 0.3 m/s blip of noise: past the rate
    # (75 m/s^2 over 4 ms), but the sink is not gone
    assert _fly(ImpactWatch.of(0.5, 1.0), [1.5, 1.5, 1.2, 1.5, 1.5], dt=0.004) == []
    # the same fall while not watched (the landing), and samples too far apart
    assert _fly(ImpactWatch.of(0.5, 1.0), [8.8, 0.0], watching=False) == []
    assert _fly(ImpactWatch.of(0.5, 1.0), [8.8, 0.0], dt=0.5) == []
