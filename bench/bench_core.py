"""Timing of the model/control core: ``python -m bench.bench_core`` from the repo root.

Prints the replication's wall time and real-time factor, and the median and p99 time of
one IB-SMC translational update, one allocation (NED), one rotational update, one
differentiator sample and one plant RK4 step (NED, quad-X with motor lag, as the mock
uses it). Aims (issue 2): 10 s replication at 1 kHz control under 2 s wall; one
translational update under 20 us.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from ibsmc_offboard import frames
from ibsmc_offboard.control.allocation import allocate_ned
from ibsmc_offboard.control.differentiator import DiffState, differentiate
from ibsmc_offboard.control.ibsmc import (
    RotationalState,
    TranslationalState,
    rotational_law,
    translational_law,
)
from ibsmc_offboard.model import hover_omega, hover_state, rk4_step
from ibsmc_offboard.params import CONFIG_DIR, load_airframe, load_gains
from ibsmc_offboard.replicate import default_config, run


def time_samples_us(fn: Callable[[], object], n: int = 20000, batch: int = 20,
                    warmup: int = 200) -> np.ndarray:
    """Time per call of ``fn`` (microseconds), one sample per batch of ``batch`` calls
    (batches beat the clock's resolution); ``n`` calls in all after ``warmup``."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(max(1, n // batch)):
        t0 = time.perf_counter_ns()
        for _ in range(batch):
            fn()
        samples.append((time.perf_counter_ns() - t0) / batch / 1000.0)
    return np.array(samples)


def time_interleaved_us(fns: list[Callable[[], object]], n: int = 20000, batch: int = 20,
                        warmup: int = 200) -> list[np.ndarray]:
    """:func:`time_samples_us` of several functions, their batches interleaved (A B C A B
    C ...) so that a machine busy for a moment slows them all alike: ratios hold."""
    for fn in fns:
        for _ in range(warmup):
            fn()
    out: list[list[float]] = [[] for _ in fns]
    for _ in range(max(1, n // batch)):
        for k, fn in enumerate(fns):
            t0 = time.perf_counter_ns()
            for _ in range(batch):
                fn()
            out[k].append((time.perf_counter_ns() - t0) / batch / 1000.0)
    return [np.array(x) for x in out]


def _time_us(fn: Callable[[], object], n: int = 20000, batch: int = 20
             ) -> tuple[float, float]:
    """Median and p99 (microseconds) of ``fn``, timed in batches to beat clock resolution."""
    a = time_samples_us(fn, n, batch)
    return float(np.median(a)), float(np.percentile(a, 99))


def main() -> None:
    gains = load_gains(CONFIG_DIR / "gains_paper.yaml")
    af_x = load_airframe(CONFIG_DIR / "airframe_x.yaml")
    rng = np.random.default_rng(0)

    walls = []
    for _ in range(3):
        res = run(default_config())
        walls.append(res.wall_time_s)
    wall = min(walls)
    cfg = res.config
    print(f"replication: {cfg.duration_s:g} s simulated, control {cfg.control_rate_hz:g} Hz, "
          f"physics {cfg.control_rate_hz * cfg.physics_substeps:g} Hz")
    print(f"  wall time {wall:.3f} s (best of 3; all {', '.join(f'{w:.3f}' for w in walls)})"
          f", real-time factor {cfg.duration_s / wall:.1f}")

    st = TranslationalState(np.array([0.01, -0.02, 0.03]))
    p_d, v_d, a_d = np.array([1.0, 2.0, -5.0]), np.array([0.5, 0.2, 0.0]), np.zeros(3)
    p, v = np.array([1.01, 1.98, -5.02]), np.array([0.45, 0.25, 0.01])
    R = frames.euler_to_matrix(0.05, -0.03, 0.3)
    a_cmd = np.array([0.8, -0.4, -0.3])
    rs = RotationalState(np.array([0.001, 0.002, -0.001]))
    I = af_x.inertia_kg_m2
    s_x = hover_state(af_x, (0.0, 0.0, -5.0), 0.3, "ned")
    omega = hover_omega(af_x) * np.array([1.01, 0.99, 1.0, 1.0])
    f, tq = rng.uniform(-0.1, 0.1, 3), rng.uniform(-0.01, 0.01, 3)

    cases: list[tuple[str, Callable[[], object]]] = [
        ("translational_law (eqs 43-53)",
         lambda: translational_law(gains.translational, st, p_d, v_d, a_d, p, v, 0.001)),
        ("allocate_ned (docs/math.md §3, tilt limit)",
         lambda: allocate_ned(a_cmd, 0.3, R, 0.5, 9.81, 0.5, 0.785, 0.12, 1.0)),
        ("rotational_law (eqs 31-42)",
         lambda: rotational_law(gains.rotational, rs, (0.1, -0.05, 0.3), (0.2, 0.1, 0.0),
                                (1.0, -1.0, 0.0), (0.09, -0.04, 0.31), (0.1, 0.1, 0.0),
                                (0.1, 0.1, 0.0), I, 0.001)),
        ("differentiate (attitude reference)",
         lambda: differentiate(DiffState(2, (0.1, 0.2, 0.3), (0.0, 0.1, 0.0),
                                         (0.0, 0.0, 0.0)), (0.11, 0.2, 0.3), 0.001)),
        ("rk4_step (NED, quad-X, motor lag)",
         lambda: rk4_step(s_x, omega, 0.001, af_x, "ned", f, tq)),
    ]
    print(f"{'per call':<40}{'median us':>12}{'p99 us':>12}")
    for name, fn in cases:
        med, p99 = _time_us(fn)
        print(f"{name:<40}{med:>12.2f}{p99:>12.2f}")


if __name__ == "__main__":
    main()
