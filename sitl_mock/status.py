"""What the mock autopilot reports: its counters, the summary line and the status a test
reads over the control channel (:mod:`sitl_mock.controlport`).

The functions read a :class:`StatusSource` (:class:`sitl_mock.sim.Simulator` is one), a
narrow view so that this module does not import the simulator.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Protocol

from .clock import Lockstep, Pacer
from .config import SimConfig
from .controlport import finite
from .endpoints import MavEndpoint
from .faults import FaultInjector
from .signing import VehicleSigning
from .vehicle import Vehicle
from .world import NoiseStreams


@dataclass
class SimStats:
    rejected_setpoints: int = 0
    handler_errors: int = 0
    commands: int = 0
    wall_s: float = 0.0
    loop_delay_n: int = 0            # setpoints with a time_boot_ms (handlers._loop_delay)
    loop_delay_sum: float = 0.0
    loop_delay_max: float = 0.0
    loop_delay_over_500ms: int = 0
    sim_s: float = 0.0
    dropped_powered_off: int = 0     # messages that arrived while the autopilot was off
    #: the largest vehicle time from a setpoint's arrival (or the time a link model or the
    #: lockstep delivers it at) to the first physics step that uses it
    input_age_max_s: float = 0.0
    setpoints_superseded: int = 0    # setpoints replaced by a newer one before any step

    @property
    def rtf(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


class StatusSource(Protocol):
    """What the reports read."""

    cfg: SimConfig
    vehicle: Vehicle
    endpoints: list[MavEndpoint]
    stats: SimStats
    pacer: Pacer
    lockstep: Lockstep | None
    streams: NoiseStreams
    stream_checkpoints: list[tuple[float, str]]
    signing: VehicleSigning
    faults: FaultInjector
    acted: dict[int, dict[str, int]]
    boot_commands: deque[dict[str, Any]]

    @property
    def reboots(self) -> list[dict[str, Any]]: ...


def clock_summary(sim: StatusSource) -> str:
    """The clock as it was held: achieved real-time factor against the ceiling, the
    times it gave way, the largest input age, superseded setpoints, the lockstep."""
    ceiling = "max" if sim.cfg.speed == 0 else f"{sim.cfg.speed:g}"
    p = sim.pacer
    text = (f"real-time factor {sim.stats.rtf:.2f} (ceiling {ceiling}), clock gave way "
            f"{p.slips} times ({p.yielded_s:.2f} s), input age max "
            f"{sim.stats.input_age_max_s * 1e3:.1f} ms, setpoints superseded "
            f"{sim.stats.setpoints_superseded}")
    ls = sim.lockstep
    if ls is not None:
        st = ls.stats
        rel = ", ".join(f"{k} {n}" for k, n in sorted(st.released.items())) or "none"
        state = "engaged" if ls.engaged else "waiting" if ls.waiting else "free"
        until = "" if math.isnan(st.released_t) else f", until t={st.released_t:.2f}"
        text += (f", lockstep {state} (engaged {st.engaged}, ticks {st.ticks}, answered "
                 f"{st.answered}, held {st.held}, waits {st.waits}{until}, released: {rel})")
    return text


def clock_status(sim: StatusSource) -> dict[str, Any]:
    p = sim.pacer
    out: dict[str, Any] = {
        "speed_ceiling": sim.cfg.speed, "rtf": sim.stats.rtf, "wall_s": sim.stats.wall_s,
        "sim_s": sim.stats.sim_s, "gave_way": p.slips, "yielded_s": p.yielded_s,
        "input_age_max_s": sim.stats.input_age_max_s,
        "setpoints_superseded": sim.stats.setpoints_superseded, "lockstep": None}
    ls = sim.lockstep
    if ls is not None:
        out["lockstep"] = {"engaged": ls.engaged, "waiting": ls.waiting, "free": ls.free,
                           "link": ls.link, "wait_s": ls.cfg.wait_s,
                           "delay_s": ls.cfg.delay_s, "grace_s": ls.cfg.grace_s,
                           **ls.stats.as_dict()}
    return out


def summary(sim: StatusSource) -> str:
    bad = sum(ep.stats.bad_frames for ep in sim.endpoints)
    unk = sum(ep.stats.unknown_ids for ep in sim.endpoints)
    err = sum(ep.stats.decode_errors for ep in sim.endpoints)
    ign = sum(ep.stats.ignored for ep in sim.endpoints)
    text = (f"frames bad {bad}, unknown id {unk}, decode errors {err}, ignored {ign}, "
            f"rejected setpoints {sim.stats.rejected_setpoints}, handler errors "
            f"{sim.stats.handler_errors}, {clock_summary(sim)}")
    if sim.signing.enabled or sim.signing.setups_applied:
        rej = sum(ep.codec.stats.rejected for ep in sim.endpoints)
        text += f", signing rejected {rej}"
    if sim.faults.events:
        text += f", faults {sum(1 for e in sim.faults.events if e.what == 'start')}"
    return text


def status(sim: StatusSource) -> dict[str, Any]:
    """The vehicle as a test wants to see it (JSON-safe: NaN goes out as null)."""
    v = sim.vehicle
    c = v.commander
    est = v.sensors.out
    st = v.world.state
    fix = v.sensors.fix
    links = {}
    for ep in sim.endpoints:
        links[ep.name] = {**vars(ep.stats), "codec": ep.codec.stats.as_dict(),
                          "signing": ep.codec.signing is not None,
                          "link_stats": {k: int(x) for k, x in vars(ep.link.stats).items()},
                          "blocked_until": ep.blocked_until}
    stats = sim.stats
    signing = sim.signing
    return {
        "ok": True, "t": v.t, "time_boot_s": v.time_boot, "powered": v.powered,
        "boots": v.boots, "boot_t": v.boot_t, "reboots": [dict(r) for r in sim.reboots],
        "commands_since_boot": list(sim.boot_commands),
        "mode": c.nav_state.px4_name, "user_mode": c.user_mode.px4_name,
        "armed": c.armed, "failsafe": c.failsafe_active, "landed": v.landed,
        "data_link": {"gcs_connection_lost": c.gcs_connection_lost,
                      "gcs_lost_count": c.gcs_lost_count, "obc_lost": c.obc_lost,
                      "obc_heard": c.obc_last_heartbeat > -1e9},
        "origin": None if v.sensors.origin is None else list(v.sensors.origin),
        "home": None if c.home is None else {
            "lat": c.home.lat, "lon": c.home.lon, "alt": c.home.alt,
            "x": c.home.x, "y": c.home.y, "z": c.home.z},
        "truth": {"p": [float(x) for x in st.p], "v": [float(x) for x in st.v]},
        "estimate": {"p": list(est.p), "v": list(est.v), "reset_counter": est.reset_counter,
                     "xy_valid": est.xy_valid},
        "gps": {"fix_type": fix.fix_type if fix is not None else None,
                "rejected_fixes": v.sensors.rejected_fixes, "resets": v.sensors.gps_resets,
                "last_reset_t": finite(v.sensors.last_reset_t),
                "invalid_since": finite(v.sensors.invalid_since)},
        "offboard_setpoint_t": finite(c.offboard.t),
        "com_of_loss_t": v.params.get("COM_OF_LOSS_T"),
        "battery_pct": 100.0 * v.battery.remaining, "motor_eff": list(v.world.motor_eff),
        "nav_events": [{"t": e[0], "mode": e[1], "failsafe": e[2],
                        "last_setpoint_t": finite(e[3])} for e in v.nav_events],
        "faults": [e.as_dict() for e in sim.faults.events],
        "streams": {"digests": sim.streams.digests(),
                    "checkpoints": [list(c) for c in sim.stream_checkpoints]},
        "pending_faults": len(sim.faults.pending),
        "acted": {str(k): dict(x) for k, x in sim.acted.items()},
        "stats": {"rejected_setpoints": stats.rejected_setpoints,
                  "handler_errors": stats.handler_errors,
                  "commands": stats.commands,
                  "loop_delay_mean_s": stats.loop_delay_sum / max(1, stats.loop_delay_n),
                  "loop_delay_max_s": stats.loop_delay_max,
                  "loop_delay_over_500ms": stats.loop_delay_over_500ms,
                  "dropped_powered_off": stats.dropped_powered_off},
        "links": links,
        "clock": clock_status(sim),
        "signing": {"enabled": signing.enabled, "fingerprint": signing.fingerprint,
                    "require": signing.require, "setups_applied": signing.setups_applied,
                    "setups_refused": signing.setups_refused, "timestamp": signing.timestamp},
    }
