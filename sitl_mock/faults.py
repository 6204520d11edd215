"""Fault injection for the mock: one small grammar, from the command line or at run time.

A fault is one line of text (``--fault SPEC``, repeatable; or ``{"fault": "SPEC"}`` on the
control channel, see :mod:`sitl_mock.control`)::

    [t=WHEN:]KIND[=VALUE][,KEY=VALUE]...

``WHEN`` is vehicle time: ``t=20`` (20 s after boot), ``t=arm+5`` (5 s after the vehicle
first arms), ``t=offboard+3`` (after it first enters OFFBOARD), ``t=now+1`` (on the
control channel: 1 s from now). Without ``t=`` the fault starts at once (at boot on the
command line). Durations take ``s`` or ``ms`` (bare numbers are seconds); ``VALUE`` is
the kind's main key (the first listed):

=================  =====================================================================
kind               keys
=================  =====================================================================
link_drop          ``for`` (s); ``link`` = offboard | gcs | tcp | serial | all (default)
                   -- nothing passes either way on the link(s) for that long
link               ``latency``, ``jitter``, ``buffer`` (ms unless suffixed), ``loss``
                   (0..1 or %), ``baud``; ``link``; ``for`` (optional: then restored)
gps_glitch         ``n``, ``e``, ``d`` (m, added to every fix); ``for`` (s; 0 or absent:
                   one fix only, a single-sample glitch; else held that long)
gps_loss           ``for`` (s, default for good): no fix at all (fix type 0)
estimator_reset    ``n``, ``e``, ``d`` (m): the local position estimate steps by that
                   much (LOCAL_POSITION_NED, ODOMETRY...), ODOMETRY.reset_counter + 1
battery            ``pct``: the remaining charge drops to that (0..100 %)
mode               ``mode`` (posctl, hold, land, AUTO.RTL, ...): the pilot's mode switch
motor              ``eff`` (0..1, thrust efficiency); ``index`` (0..3, default 0);
                   ``for`` (optional)
gust               ``n``, ``e``, ``d`` (m/s, peak of a 1-cosine gust); ``for`` (s, the
                   gust's length, default 2)
turbulence         ``sigma`` (m/s): the Gauss-Markov gust level from now on
wind               ``n``, ``e``, ``d`` (m/s): the steady wind from now on
reboot             ``down`` (s, default 2: about a Pixhawk's reset to its first MAVLink
                   message): the autopilot resets at once, armed or not (watchdog,
                   brown-out): motors stop, the airframe falls under the plant's
                   dynamics, nothing is sent or heard for ``down``, then it boots as
                   at power-up (time_boot_ms from 0, sequence numbers from 0, default
                   streams, disarmed in Hold; same ports; see ``Simulator.reboot``)
=================  =====================================================================

Examples: ``t=20:link_drop=1.5s``, ``t=offboard+4:gps_glitch,n=10,for=10s``,
``t=arm+6:estimator_reset,n=2,e=-1``, ``t=arm+3:motor=0.7,index=2``,
``link,latency=20ms,jitter=130ms,loss=5%``, ``t=offboard+5:reboot=1s``.

Parsing is pure (:func:`parse_fault`); :class:`FaultInjector` schedules and applies them
to a :class:`~sitl_mock.sim.Simulator` in vehicle time.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any, Protocol

from ibsmc_offboard.errors import UsageError

from .config import LinkSpec, parse_link_spec
from .endpoints import MavEndpoint
from .px4_defs import mode_from_name
from .vehicle import Vehicle

log = logging.getLogger(__name__)

LINK_NAMES = ("offboard", "gcs", "tcp", "serial", "all")
ANCHORS = ("boot", "arm", "offboard", "now")

#: kind -> (main key, allowed keys)
KINDS: dict[str, tuple[str | None, tuple[str, ...]]] = {
    "link_drop": ("for", ("for", "link")),
    "link": (None, ("latency", "jitter", "buffer", "loss", "baud", "link", "for")),
    "gps_glitch": (None, ("n", "e", "d", "for")),
    "gps_loss": ("for", ("for",)),
    "estimator_reset": (None, ("n", "e", "d")),
    "battery": ("pct", ("pct",)),
    "mode": ("mode", ("mode",)),
    "motor": ("eff", ("eff", "index", "for")),
    "gust": (None, ("n", "e", "d", "for")),
    "turbulence": ("sigma", ("sigma",)),
    "wind": (None, ("n", "e", "d")),
    "reboot": ("down", ("down",)),
}
#: A reset's time from power-off to the first MAVLink message of the new boot, s: about
#: what a Pixhawk takes (bootloader, NuttX, PX4's start-up; 1-5 s on real hardware)
DEFAULT_BOOT_S = 2.0
_LINK_KEYS = ("latency", "jitter", "buffer", "loss", "baud")


@dataclass(frozen=True)
class FaultSpec:
    """One parsed fault: ``kind``, when (``anchor`` + ``delay_s``), and its values."""

    kind: str
    anchor: str = "now"          # boot | arm | offboard | now
    delay_s: float = 0.0
    values: tuple[tuple[str, Any], ...] = ()
    text: str = ""

    def get(self, key: str, default: Any = None) -> Any:
        for k, v in self.values:
            if k == key:
                return v
        return default

    @property
    def duration_s(self) -> float | None:
        d = self.get("for")
        return None if d is None else float(d)

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "anchor": self.anchor, "delay_s": self.delay_s,
                **{k: v for k, v in self.values}, "text": self.text}


def _seconds(text: str, what: str, spec: str) -> float:
    raw = text.strip().lower()
    try:
        if raw.endswith("ms"):
            val = float(raw[:-2]) / 1000.0
        elif raw.endswith("s"):
            val = float(raw[:-1])
        else:
            val = float(raw)
    except ValueError:
        raise UsageError(f"fault {spec!r}: {what} {text!r} is not a duration") from None
    if not (math.isfinite(val) or val == math.inf) or val < 0:
        raise UsageError(f"fault {spec!r}: {what} must be a duration >= 0")
    return val


def _number(text: str, what: str, spec: str) -> float:
    try:
        val = float(text.strip().rstrip("%"))
    except ValueError:
        raise UsageError(f"fault {spec!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(val):
        raise UsageError(f"fault {spec!r}: {what} must be finite")
    return val


def _when(text: str, spec: str) -> tuple[str, float]:
    raw = text.strip().lower()
    for anchor in ("arm", "offboard", "now", "boot"):
        if raw.startswith(anchor):
            rest = raw[len(anchor):].strip()
            if not rest:
                return anchor, 0.0
            if not rest.startswith("+"):
                raise UsageError(f"fault {spec!r}: t={text} (expected {anchor}+SECONDS)")
            return anchor, _seconds(rest[1:], "t", spec)
    return "boot", _seconds(raw, "t", spec)


def parse_fault(text: str) -> FaultSpec:
    """Parse one fault line (see the module docstring); UsageError naming it if bad."""
    spec = text.strip()
    if not spec:
        raise UsageError("fault: empty specification")
    anchor, delay = "now", 0.0
    body = spec
    if body.lower().startswith("t="):
        head, sep, rest = body.partition(":")
        if not sep:
            raise UsageError(f"fault {spec!r}: expected t=WHEN:KIND...")
        anchor, delay = _when(head[2:], spec)
        body = rest
    items = [x.strip() for x in body.split(",") if x.strip()]
    if not items:
        raise UsageError(f"fault {spec!r}: no fault kind")
    first = items[0]
    kind, _, main = first.partition("=")
    kind = kind.strip().lower()
    if kind not in KINDS:
        raise UsageError(f"fault {spec!r}: unknown kind {kind!r} ({', '.join(KINDS)})")
    main_key, allowed = KINDS[kind]
    raw: dict[str, str] = {}
    if main.strip():
        if main_key is None:
            raise UsageError(f"fault {spec!r}: {kind} takes keys only ({', '.join(allowed)})")
        raw[main_key] = main.strip()
    for item in items[1:]:
        if "=" not in item:
            raise UsageError(f"fault {spec!r}: {item!r} is not key=value")
        k, v = (s.strip() for s in item.split("=", 1))
        k = k.lower()
        if k not in allowed:
            raise UsageError(f"fault {spec!r}: {kind} has no key {k!r} ({', '.join(allowed)})")
        if k in raw:
            raise UsageError(f"fault {spec!r}: {k} given twice")
        raw[k] = v
    values: dict[str, Any] = {}
    for k, v in raw.items():
        if k in ("for", "down"):
            values[k] = _seconds(v, k, spec)
        elif k == "link":
            name = v.lower()
            if name not in LINK_NAMES:
                raise UsageError(f"fault {spec!r}: link {v!r} ({', '.join(LINK_NAMES)})")
            values[k] = name
        elif k == "mode":
            try:
                values[k] = mode_from_name(v).px4_name
            except ValueError as exc:
                raise UsageError(f"fault {spec!r}: {exc}") from None
        elif k in _LINK_KEYS:
            try:
                parse_link_spec(f"{k}={v}")       # validates; kept as text for later
            except UsageError as exc:
                raise UsageError(f"fault {spec!r}: {exc}") from None
            values[k] = v
        elif k == "index":
            idx = _number(v, k, spec)
            if idx not in (0, 1, 2, 3):
                raise UsageError(f"fault {spec!r}: motor index must be 0..3")
            values[k] = int(idx)
        else:
            values[k] = _number(v, k, spec)
    _check(kind, values, spec)
    return FaultSpec(kind, anchor, delay, tuple(values.items()), spec)


def _check(kind: str, values: dict[str, Any], spec: str) -> None:
    if kind == "link_drop" and "for" not in values:
        raise UsageError(f"fault {spec!r}: link_drop needs a duration (link_drop=1.5s)")
    if kind == "link" and not any(k in values for k in _LINK_KEYS):
        raise UsageError(f"fault {spec!r}: link needs latency, jitter, loss, baud or buffer")
    if kind == "battery" and ("pct" not in values or not 0.0 <= values["pct"] <= 100.0):
        raise UsageError(f"fault {spec!r}: battery needs pct within 0..100")
    if kind == "mode" and "mode" not in values:
        raise UsageError(f"fault {spec!r}: mode needs a mode (mode=posctl)")
    if kind == "motor" and ("eff" not in values or not 0.0 <= values["eff"] <= 1.0):
        raise UsageError(f"fault {spec!r}: motor needs eff within 0..1")
    if kind == "turbulence" and ("sigma" not in values or not 0.0 <= values["sigma"] <= 50.0):
        raise UsageError(f"fault {spec!r}: turbulence needs sigma within 0..50 m/s")
    for k in ("n", "e", "d"):
        limit = 1e4 if kind in ("gps_glitch", "estimator_reset") else 100.0
        if k in values and abs(values[k]) > limit:
            raise UsageError(f"fault {spec!r}: {k} beyond {limit:g}")
    if kind == "gust" and values.get("for", 2.0) <= 0:
        raise UsageError(f"fault {spec!r}: a gust needs a length > 0")
    if kind == "reboot" and not 0.0 <= values.get("down", DEFAULT_BOOT_S) <= 600.0:
        raise UsageError(f"fault {spec!r}: reboot down time must be within 0..600 s")


# ---------------------------------------------------------------------------- injector


@dataclass
class _Pending:
    spec: FaultSpec
    at: float | None = None          # absolute vehicle time once the anchor is known


@dataclass
class FaultEvent:
    """One applied (or ended) fault, in vehicle time, for the status report."""

    t: float
    kind: str
    what: str                        # "start" | "end"
    text: str
    detail: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"t": round(self.t, 4), "kind": self.kind, "what": self.what,
                "text": self.text, **self.detail}


class FaultTarget(Protocol):
    """What a fault acts on (:class:`sitl_mock.sim.Simulator` is one): the vehicle, the
    MAVLink endpoints and the reboot, a narrow view so that this module does not import the
    simulator that owns the injector."""

    vehicle: Vehicle
    endpoints: list[MavEndpoint]

    def reboot(self, t: float, cause: str, *, down_s: float = ...,
               delay_s: float = ...) -> bool: ...


class FaultInjector:
    """Pending and active faults of one simulator; :meth:`poll` runs between steps."""

    def __init__(self, sim: FaultTarget) -> None:
        self.sim = sim
        self.pending: list[_Pending] = []
        self._ends: list[tuple[float, FaultSpec, dict[str, Any]]] = []
        self.events: list[FaultEvent] = []
        self.next_t = math.inf
        self.arm_t: float | None = None
        self.offboard_t: float | None = None

    def add(self, spec: FaultSpec, now: float) -> None:
        p = _Pending(spec)
        if spec.anchor == "now":
            p.at = now + spec.delay_s
        elif spec.anchor == "boot":
            p.at = spec.delay_s
        self.pending.append(p)
        self._resolve()

    def _resolve(self) -> None:
        nxt = math.inf
        for p in self.pending:
            if p.at is None:
                base = self.arm_t if p.spec.anchor == "arm" else self.offboard_t
                if base is not None:
                    p.at = base + p.spec.delay_s
            if p.at is not None:
                nxt = min(nxt, p.at)
        for end, _, _ in self._ends:
            nxt = min(nxt, end)
        self.next_t = nxt

    def watch(self, t: float) -> None:
        """Note the first arming and the first OFFBOARD (the anchors); once per chunk."""
        c = self.sim.vehicle.commander
        changed = False
        if self.arm_t is None and c.armed:
            self.arm_t = c.armed_at
            changed = True
        if self.offboard_t is None and self.sim.vehicle.ever_offboard:
            self.offboard_t = self.sim.vehicle.first_offboard_t
            changed = True
        if changed and self.pending:
            self._resolve()

    def poll(self, t: float) -> None:
        """Apply what is due at vehicle time ``t`` and end what has run its course."""
        if t + 1e-9 < self.next_t:
            return
        due = [p for p in self.pending if p.at is not None and p.at <= t + 1e-9]
        if due:
            self.pending = [p for p in self.pending if p not in due]
            for p in due:
                self._start(p.spec, t)
        ends = [e for e in self._ends if e[0] <= t + 1e-9]
        if ends:
            self._ends = [e for e in self._ends if e[0] > t + 1e-9]
            for _, spec, undo in ends:
                self._end(spec, undo, t)
        self._resolve()

    # ------------------------------------------------------------------ apply

    def _links(self, spec: FaultSpec) -> list[Any]:
        name = spec.get("link", "all")
        eps = [ep for ep in self.sim.endpoints if name == "all" or ep.name == name]
        return eps

    def _start(self, spec: FaultSpec, t: float) -> None:
        sim = self.sim
        v = sim.vehicle
        kind = spec.kind
        undo: dict[str, Any] = {}
        detail: dict[str, Any] = {}
        dur = spec.duration_s
        if kind == "link_drop":
            assert dur is not None
            for ep in self._links(spec):
                ep.block(t, t + dur)
            detail["links"] = [ep.name for ep in self._links(spec)]
        elif kind == "link":
            old: dict[str, LinkSpec | None] = {}
            for ep in self._links(spec):
                current = ep.link_spec or LinkSpec()
                text = ",".join(f"{k}={spec.get(k)}" for k in _LINK_KEYS
                                if spec.get(k) is not None)
                old[ep.name] = ep.link_spec
                ep.set_link_spec(parse_link_spec(text, current))
            undo["links"] = old
            detail["links"] = sorted(old)
        elif kind == "gps_glitch":
            off = (float(spec.get("n", 0.0)), float(spec.get("e", 0.0)),
                   float(spec.get("d", 0.0)))
            v.sensors.set_glitch(off, t, dur if dur else None)
        elif kind == "gps_loss":
            v.sensors.set_gps_loss(t, dur if dur is not None and math.isfinite(dur) else None)
        elif kind == "estimator_reset":
            step = (float(spec.get("n", 0.0)), float(spec.get("e", 0.0)),
                    float(spec.get("d", 0.0)))
            v.sensors.estimator_reset(step)
            detail["reset_counter"] = v.sensors.out.reset_counter
        elif kind == "battery":
            b = v.battery
            b.consumed_mah = b.capacity_mah * (1.0 - float(spec.get("pct")) / 100.0)
        elif kind == "mode":
            ok = v.commander.request_mode(mode_from_name(str(spec.get("mode"))), t, force=True)
            detail["accepted"] = ok
        elif kind == "motor":
            idx = int(spec.get("index", 0))
            undo["index"], undo["eff"] = idx, v.world.motor_eff[idx]
            v.world.set_motor_efficiency(idx, float(spec.get("eff")))
        elif kind == "gust":
            vec = (float(spec.get("n", 0.0)), float(spec.get("e", 0.0)),
                   float(spec.get("d", 0.0)))
            dur = float(spec.get("for", 2.0))
            v.world.add_gust(t, dur, vec)
        elif kind == "turbulence":
            v.world.set_wind(gust_sigma_m_s=float(spec.get("sigma")))
        elif kind == "wind":
            v.world.set_wind(wind_ned_m_s=(float(spec.get("n", 0.0)),
                                           float(spec.get("e", 0.0)),
                                           float(spec.get("d", 0.0))))
        elif kind == "reboot":
            down = float(spec.get("down", DEFAULT_BOOT_S))
            detail["armed"] = v.commander.armed and v.powered
            detail["accepted"] = sim.reboot(t, "fault", down_s=down)
            detail["boot_at"] = t + down
        log.warning("t=%.2f fault %s", t, spec.text)
        self._event(t, spec, "start", detail)
        if dur is not None and dur > 0 and math.isfinite(dur):
            # the sensors, endpoints and world end their own faults; this records the end
            # (and undoes a link or motor change)
            self._ends.append((t + dur, spec, undo))

    def _end(self, spec: FaultSpec, undo: dict[str, Any], t: float) -> None:
        if spec.kind == "link" and undo:
            for ep in self.sim.endpoints:
                if ep.name in undo["links"]:
                    ep.set_link_spec(undo["links"][ep.name] or LinkSpec())
        elif spec.kind == "motor" and undo:
            self.sim.vehicle.world.set_motor_efficiency(undo["index"], undo["eff"])
        log.warning("t=%.2f fault ended: %s", t, spec.text)
        self._event(t, spec, "end", {})

    def _event(self, t: float, spec: FaultSpec, what: str, detail: dict[str, Any]) -> None:
        self.events.append(FaultEvent(t, spec.kind, what, spec.text, dict(detail)))
        if len(self.events) > 1000:
            del self.events[:100]


__all__ = ["DEFAULT_BOOT_S", "KINDS", "FaultEvent", "FaultInjector", "FaultSpec",
           "parse_fault"]
