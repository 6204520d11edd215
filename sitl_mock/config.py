"""The mock's run configuration (one frozen dataclass) and the small parsers the CLI uses."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from ibsmc_offboard.errors import UsageError

from .clock import LockstepConfig
from .data import CONFIG_DIR
from .geo import parse_angle

#: The stadium's P1 (docs/math.md §7: 24 58'05.9"N 121 11'25.2"E). The paper gives no altitude;
#: 30 m AMSL is assumed (the campus lies on the Taoyuan tableland, roughly 20-40 m).
HOME_P1: tuple[float, float, float] = (
    parse_angle("24°58'05.9\"N", "lat"), parse_angle("121°11'25.2\"E", "lon"), 30.0)

DEFAULT_AIRFRAME = CONFIG_DIR / "airframe_x.yaml"


@dataclass(frozen=True)
class LinkSpec:
    """A link's impairments, in vehicle (simulated) time.

    ``latency_s`` one-way delay, ``jitter_s`` extra uniform delay in [0, jitter] (order is
    kept, like a radio), ``loss`` probability of losing each MAVLink frame, ``baud``
    serial rate of a radio (10 bits a byte; 0 = unlimited), ``buffer_s`` how many seconds
    of traffic the radio buffers before it drops frames.
    """

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    baud: int = 0
    buffer_s: float = 1.0

    @property
    def active(self) -> bool:
        return bool(self.latency_s > 0 or self.jitter_s > 0 or self.loss > 0 or self.baud > 0)


@dataclass(frozen=True)
class SimConfig:
    """Everything ``ibsmc-sim`` can be told (see ``sitl_mock.cli`` for the options)."""

    airframe: Path = DEFAULT_AIRFRAME
    speed: float = 1.0                  # simulated seconds per wall second; 0 = flat out
    physics_rate_hz: float = 500.0
    control_rate_hz: float = 250.0      # attitude + rate loops (PX4 SITL: 250 Hz gyro)
    position_rate_hz: float = 100.0     # estimator + position loop (EKF2 at 100 Hz)
    seed: int = 0
    home: tuple[float, float, float] = HOME_P1
    yaw_deg: float = 0.0                # initial heading
    instance: int = 0
    host: str = "127.0.0.1"             # address the UDP/TCP endpoints bind
    remote_host: str = "127.0.0.1"      # where PX4 sends before a peer is heard
    offboard_port: int | None = None    # default 14580 + instance
    offboard_remote_port: int | None = None   # default 14540 + instance (14549 above 9)
    gcs_port: int | None = None         # default 18570 + instance
    gcs_remote_port: int = 14550
    gcs: bool = True
    tcp_port: int | None = None
    serial: bool = False
    wind_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_m_s: float = 0.0
    paper_disturbances: bool = False
    truth_path: Path | None = None
    truth_rate_hz: float = 50.0
    gps_noise: bool = True
    #: "m8n" (a NEO-M8N's metre-level drift) or "sitl" (PX4 SITL's simulated GPS, a few
    #: cm: sitl_mock/sensors.py); ibsmc-sim's --gps-noise defaults to sitl
    gps_profile: str = "m8n"
    gps_rate_hz: float = 10.0           # NEO-M8N: 5-10 Hz
    links: dict[str, LinkSpec] = field(default_factory=dict)   # offboard/gcs/tcp/serial
    duration_s: float | None = None
    params: dict[str, float] = field(default_factory=dict)     # initial parameter overrides
    stats_interval_s: float = 10.0      # wall seconds between log lines with the RTF
    signing_key: Path | None = None     # PX4's key file (absent: signing off until provisioned)
    signing_require: bool = True        # with a key: reject unsigned frames (but HEARTBEAT...)
    signing_timestamp: Path | None = None   # default: the key file + ".ts"
    control_port: int | None = None     # UDP JSON control channel on host (0: ephemeral)
    faults: tuple[str, ...] = ()        # --fault specifications (sitl_mock.faults)
    lockstep: LockstepConfig | None = None   # --lockstep (sitl_mock.clock); None: free-run
    mass_scale: float = 1.0             # --mass-scale: the plant's mass / the airframe's

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed) and self.speed >= 0):
            raise UsageError("--speed must be >= 0 (0 runs as fast as possible)")
        if not 50.0 <= self.physics_rate_hz <= 10000.0:
            raise UsageError("--physics-rate must be within 50..10000 Hz")
        if not 0 <= self.instance <= 200:
            raise UsageError("--instance must be within 0..200")
        if not 0.1 <= self.truth_rate_hz <= self.physics_rate_hz:
            raise UsageError("--truth-rate must be within 0.1 Hz and the physics rate")
        if not 1.0 <= self.gps_rate_hz <= 20.0:
            raise UsageError("--gps-rate must be within 1..20 Hz")
        if self.duration_s is not None and not self.duration_s > 0:
            raise UsageError("--duration must be > 0")
        if self.control_port is not None and not 0 <= self.control_port <= 65535:
            raise UsageError("--control-port must be within 0..65535")
        if not (math.isfinite(self.mass_scale) and 0.5 <= self.mass_scale <= 1.5):
            raise UsageError("--mass-scale must be within 0.5..1.5")
        ls = self.lockstep
        if ls is not None:
            if not (math.isfinite(ls.delay_s) and 0.0 <= ls.delay_s <= 1.0):
                raise UsageError("--lockstep-delay must be within 0..1000 ms")
            if not (math.isfinite(ls.grace_s) and 0.1 <= ls.grace_s <= 600.0):
                raise UsageError("--lockstep-grace must be within 0.1..600 s")
            if not (math.isfinite(ls.wait_s) and 0.1 <= ls.wait_s <= 3600.0):
                raise UsageError("--lockstep-wait must be within 0.1..3600 s")

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def ports(self) -> dict[str, tuple[int, int]]:
        """Link name -> (local port, remote port) as PX4 SITL offsets them (PX4
        init.d-posix/px4-rc.mavlink)."""
        i = self.instance
        off_local = self.offboard_port if self.offboard_port is not None else 14580 + i
        off_remote = self.offboard_remote_port if self.offboard_remote_port is not None \
            else (14540 + i if i <= 9 else 14549)
        out = {"offboard": (off_local, off_remote)}
        if self.gcs:
            out["gcs"] = (self.gcs_port if self.gcs_port is not None else 18570 + i,
                          self.gcs_remote_port)
        return out


def parse_home(text: str) -> tuple[float, float, float]:
    """``lat,lon,alt`` in decimal degrees or DMS, alt in m AMSL."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise UsageError(f"--home {text!r}: expected lat,lon,alt (e.g. 24.968,121.190,30)")
    try:
        lat = parse_angle(parts[0], "lat")
        lon = parse_angle(parts[1], "lon")
        alt = float(parts[2])
    except ValueError as exc:
        raise UsageError(f"--home {text!r}: {exc}") from None
    if not math.isfinite(alt) or not -500.0 <= alt <= 9000.0:
        raise UsageError(f"--home {text!r}: altitude must be within -500..9000 m")
    return lat, lon, alt


def parse_vector(text: str, what: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UsageError(f"{what} {text!r}: expected three numbers n,e,d") from None
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"{what} {text!r}: expected three finite numbers n,e,d")
    return values[0], values[1], values[2]


def parse_link_spec(text: str, base: LinkSpec | None = None) -> LinkSpec:
    """``latency=20ms,jitter=5ms,loss=0.01,baud=57600,buffer=1s`` (ms or s; loss 0..1 or %)."""
    values = {"latency_s": 0.0, "jitter_s": 0.0, "loss": 0.0, "baud": 0, "buffer_s": 1.0}
    if base is not None:
        values = {"latency_s": base.latency_s, "jitter_s": base.jitter_s, "loss": base.loss,
                  "baud": base.baud, "buffer_s": base.buffer_s}
    for item in filter(None, (x.strip() for x in text.split(","))):
        if "=" not in item:
            raise UsageError(f"link spec {text!r}: {item!r} is not key=value")
        key, raw = (s.strip().lower() for s in item.split("=", 1))
        if key not in ("latency", "jitter", "buffer", "loss", "baud"):
            raise UsageError(f"link spec {text!r}: unknown key {key!r} "
                             "(latency, jitter, loss, baud, buffer)")
        try:
            if key in ("latency", "jitter", "buffer"):
                if raw.endswith("ms"):
                    val = float(raw[:-2]) / 1000.0
                elif raw.endswith("s"):
                    val = float(raw[:-1])
                else:
                    val = float(raw) / 1000.0       # bare numbers are milliseconds
                if not (math.isfinite(val) and val >= 0):
                    raise ValueError
                values[f"{key}_s"] = val
            elif key == "loss":
                val = float(raw[:-1]) / 100.0 if raw.endswith("%") else float(raw)
                if not 0.0 <= val <= 1.0:
                    raise ValueError
                values["loss"] = val
            elif key == "baud":
                b = int(raw)
                if not 0 <= b <= 100_000_000:
                    raise ValueError
                values["baud"] = b
        except ValueError:
            raise UsageError(f"link spec {text!r}: bad value for {key}: {raw!r}") from None
    return LinkSpec(float(values["latency_s"]), float(values["jitter_s"]),
                    float(values["loss"]), int(values["baud"]), float(values["buffer_s"]))
