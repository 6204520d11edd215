"""The vehicle the mock simulates: its airframe file, read by the mock itself.

An airframe file (``configs/airframe_*.yaml``, ``type: airframe``, ``version: 1``) holds
the quadrotor's physical description in SI units: mass, arm length, inertia, gravity,
the rotor thrust and drag coefficients (paper eq 4), the rotor speed range (or a
thrust-to-weight ratio that sets the maximum), translational and rotational drag
(k1..k3 of eq 10, k4..k6 of eq 18), rotor inertia (eq 17) and the motor time constant.
The format is shared with the client, which designs its controller for the same files,
as the wire is; the reader is not: this one is the mock's, so a mistake in either reader
shows up as a disagreement between what the client designs for and what the mock flies.

The reader refuses what it cannot trust with one line naming the file, the line and the
key: a file that is not a regular UTF-8 file of at most 1 MiB, YAML aliases, anything
nested (the format is flat: numbers, three-number lists and a few names), a key given
twice, an unknown key, a value that is not a finite number or lies outside
:data:`RANGES`, and a vehicle that cannot hover.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from ibsmc_offboard.errors import ConfigError
from ibsmc_offboard.fileio import read_text

from .data import CONFIG_DIR

#: the largest airframe file read (it holds some twenty lines)
MAX_BYTES = 1 << 20

Vec3 = tuple[float, float, float]

#: every number an airframe file may hold: key -> (lowest, highest); wide enough for any
#: multicopter from a 30 g micro to a 100 kg lifter, the paper's Table 1 inside
RANGES: dict[str, tuple[float, float]] = {
    "mass_kg": (0.01, 1000.0),
    "arm_length_m": (0.01, 10.0),
    "inertia_kg_m2": (1e-7, 1000.0),
    "gravity_m_s2": (1.0, 30.0),
    "thrust_coeff_n_s2": (1e-10, 1.0),
    "drag_coeff_n_m_s2": (1e-12, 1.0),
    "rotor_speed_min_rad_s": (0.0, 1e5),
    "rotor_speed_max_rad_s": (1.0, 1e5),
    "thrust_to_weight": (1.0, 20.0),
    "translational_drag_n_s_m": (0.0, 100.0),
    "rotational_drag_n_m_s": (0.0, 100.0),
    "rotor_inertia_kg_m2": (0.0, 1.0),
    "motor_time_constant_s": (0.0, 1.0),
}
_VECTORS = {"inertia_kg_m2", "translational_drag_n_s_m", "rotational_drag_n_m_s"}
_TEXT = {"type", "name", "geometry"}
_KEYS = set(RANGES) | _TEXT | {"version"}


@dataclass(frozen=True)
class Airframe:
    """The quadrotor the mock flies (SI units; the file's keys)."""

    name: str
    geometry: str                      # "plus" (the paper's eq 7) or "x" (PX4 quad-X)
    mass_kg: float
    arm_length_m: float
    inertia_kg_m2: Vec3
    gravity_m_s2: float
    thrust_coeff_n_s2: float           # kt, paper eq 4
    drag_coeff_n_m_s2: float           # kd, paper eq 4
    rotor_speed_min_rad_s: float
    rotor_speed_max_rad_s: float
    translational_drag_n_s_m: Vec3 = (0.0, 0.0, 0.0)   # k1..k3, eq 10
    rotational_drag_n_m_s: Vec3 = (0.0, 0.0, 0.0)      # k4..k6, eq 18
    rotor_inertia_kg_m2: float = 0.0                   # Ir, eq 17
    motor_time_constant_s: float = 0.0                 # first-order rotor lag

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def max_thrust_n(self) -> float:
        return 4.0 * self.thrust_coeff_n_s2 * self.rotor_speed_max_rad_s ** 2

    @property
    def hover_rotor_speed_rad_s(self) -> float:
        """Each rotor carries a quarter of the weight (eq 5)."""
        return math.sqrt(self.weight_n / (4.0 * self.thrust_coeff_n_s2))

    @property
    def hover_thrust_norm(self) -> float:
        """Collective thrust at hover over the maximum (the true ``MPC_THR_HOVER``)."""
        return self.weight_n / self.max_thrust_n


class _FlatLoader(yaml.SafeLoader):
    """PyYAML's safe loader refusing aliases and nesting below one list."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(  # type: ignore[override]  # (types-PyYAML: -> Node)
            self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        mark = self.peek_event().start_mark
        if self.check_event(yaml.AliasEvent):
            raise yaml.composer.ComposerError(None, None, "aliases (*name) are not accepted",
                                              mark)
        self._depth += 1
        try:
            if self._depth > 3:      # the document, a key's value, a list's item
                raise yaml.composer.ComposerError(None, None, "nested too deep (an "
                                                  "airframe file is flat)", mark)
            return super().compose_node(parent, index)  # type: ignore[no-any-return]
        finally:
            self._depth -= 1


def _number(value: Any, where: str, key: str, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ConfigError(f"must be a number, got {value!r}"[:120], file=where, key=key)
    try:
        v = float(value)
    except (ValueError, OverflowError):
        raise ConfigError(f"must be a number, got {str(value)[:40]!r}", file=where,
                          key=key) from None
    if not math.isfinite(v):
        raise ConfigError(f"must be finite, got {value!r}", file=where, key=key)
    if not lo <= v <= hi:
        raise ConfigError(f"must be within {lo:g}..{hi:g}, got {v:g}", file=where, key=key)
    return v


def parse_airframe(text: str, path: str = "<airframe>") -> Airframe:
    """The :class:`Airframe` of an airframe file's text (``path`` names it in errors)."""
    loader = _FlatLoader(text)
    try:
        node = loader.get_single_node()
        if not isinstance(node, yaml.MappingNode):
            raise ConfigError("must be a mapping of keys (type: airframe ...)", file=path,
                              line=1)
        values: dict[str, Any] = {}
        lines: dict[str, int] = {}
        for knode, vnode in node.value:
            line = knode.start_mark.line + 1
            key = loader.construct_object(knode)
            if not isinstance(key, str):
                raise ConfigError("a key must be a name", file=path, line=line)
            if key in values:
                raise ConfigError("given twice", file=path, line=line, key=key)
            if key not in _KEYS:
                raise ConfigError(f"unknown key (known: {', '.join(sorted(_KEYS))})",
                                  file=path, line=line, key=key)
            values[key] = loader.construct_object(vnode, deep=True)
            lines[key] = line
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        why = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"not valid YAML: {why}", file=path,
                          line=mark.line + 1 if mark is not None else None) from None
    finally:
        loader.dispose()

    def at(key: str) -> str:
        return f"{path}:{lines[key]}" if key in lines else path

    if values.get("type") != "airframe":
        raise ConfigError(f"type must be 'airframe', got {values.get('type')!r}", file=at("type"),
                          key="type")
    if values.get("version") != 1:
        raise ConfigError(f"version must be 1, got {values.get('version')!r}",
                          file=at("version"), key="version")
    geometry = values.get("geometry", "plus")
    if geometry not in ("plus", "x"):
        raise ConfigError(f"must be 'plus' or 'x', got {geometry!r}", file=at("geometry"),
                          key="geometry")

    def num(key: str, default: float | None = None) -> float:
        if key not in values:
            if default is None:
                raise ConfigError("missing", file=path, key=key)
            return default
        return _number(values[key], at(key), key, *RANGES[key])

    def vec(key: str, default: Vec3 | None = None) -> Vec3:
        if key not in values:
            if default is None:
                raise ConfigError("missing", file=path, key=key)
            return default
        v = values[key]
        if not isinstance(v, list):
            if key == "inertia_kg_m2":
                raise ConfigError("must be a list of three numbers [x, y, z]",
                                  file=at(key), key=key)
            x = _number(v, at(key), key, *RANGES[key])
            return (x, x, x)
        if len(v) != 3:
            raise ConfigError(f"must hold three numbers, got {len(v)}", file=at(key), key=key)
        a, b, c = (_number(x, at(key), key, *RANGES[key]) for x in v)
        return (a, b, c)

    mass, g, kt = num("mass_kg"), num("gravity_m_s2"), num("thrust_coeff_n_s2")
    if "rotor_speed_max_rad_s" in values and "thrust_to_weight" in values:
        raise ConfigError("give rotor_speed_max_rad_s or thrust_to_weight, not both",
                          file=at("thrust_to_weight"), key="thrust_to_weight")
    if "rotor_speed_max_rad_s" in values:
        omax = num("rotor_speed_max_rad_s")
    else:
        tw = num("thrust_to_weight", 2.0)
        if tw <= 1.0:
            raise ConfigError("must be above 1", file=at("thrust_to_weight"),
                              key="thrust_to_weight")
        omax = math.sqrt(tw * mass * g / (4.0 * kt))
    omin = num("rotor_speed_min_rad_s", 0.0)
    if omin >= omax:
        raise ConfigError("must be below the maximum rotor speed",
                          file=at("rotor_speed_min_rad_s"), key="rotor_speed_min_rad_s")
    if 4.0 * kt * omax ** 2 <= mass * g:
        raise ConfigError("thrust-to-weight <= 1: the vehicle cannot hover",
                          file=at("rotor_speed_max_rad_s"), key="rotor_speed_max_rad_s")
    name = values.get("name", Path(path).stem or "airframe")
    if not isinstance(name, str):
        raise ConfigError("must be text", file=at("name"), key="name")
    return Airframe(
        name=name, geometry=geometry, mass_kg=mass, arm_length_m=num("arm_length_m"),
        inertia_kg_m2=vec("inertia_kg_m2"), gravity_m_s2=g, thrust_coeff_n_s2=kt,
        drag_coeff_n_m_s2=num("drag_coeff_n_m_s2"), rotor_speed_min_rad_s=omin,
        rotor_speed_max_rad_s=omax,
        translational_drag_n_s_m=vec("translational_drag_n_s_m", (0.0, 0.0, 0.0)),
        rotational_drag_n_m_s=vec("rotational_drag_n_m_s", (0.0, 0.0, 0.0)),
        rotor_inertia_kg_m2=num("rotor_inertia_kg_m2", 0.0),
        motor_time_constant_s=num("motor_time_constant_s", 0.0))


def load_airframe(path: str | Path = CONFIG_DIR / "airframe_x.yaml") -> Airframe:
    """Read an airframe file (a regular UTF-8 file of at most :data:`MAX_BYTES`)."""
    text = read_text(path, max_bytes=MAX_BYTES, what="airframe file")
    return parse_airframe(text, str(path))
