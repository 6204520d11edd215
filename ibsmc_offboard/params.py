"""Frozen parameter sets (airframe, IB-SMC gains) loaded from self-describing YAML.

One dataclass per parameter set (the value types live in :mod:`.paramtypes`); the loaders reject
unknown keys and impossible values with an error that names the file, line and key.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from .data import CONFIG_DIR as CONFIG_DIR  # the packaged configs, re-exported
from .errors import ConfigError
from .paramtypes import Airframe as Airframe  # the value types, re-exported for the loaders' users
from .paramtypes import Gains as Gains
from .paramtypes import Geometry as Geometry
from .paramtypes import LoopGains as LoopGains
from .paramtypes import SatMode as SatMode
from .paramtypes import Vec3 as Vec3
from .yamlio import (
    Document,
    get_number,
    get_section,
    get_text,
    get_vector,
    load_document,
    reject_unknown,
)

#: Every number an airframe file may hold: key -> (lowest, highest, unit); a value outside
#: is refused naming the key (docs/inputs.md lists the same table). Wide enough for any
#: multicopter from a 30 g micro to a 100 kg lifter; the paper's Table 1 sits inside.
AIRFRAME_RANGES: dict[str, tuple[float, float, str]] = {
    "mass_kg": (0.01, 1000.0, "kg"),
    "arm_length_m": (0.01, 10.0, "m"),
    "inertia_kg_m2": (1e-7, 1000.0, "kg m^2"),
    "gravity_m_s2": (1.0, 30.0, "m/s^2"),
    "thrust_coeff_n_s2": (1e-10, 1.0, "N s^2"),
    "drag_coeff_n_m_s2": (1e-12, 1.0, "N m s^2"),
    "rotor_speed_min_rad_s": (0.0, 1e5, "rad/s"),
    "rotor_speed_max_rad_s": (1.0, 1e5, "rad/s"),
    "thrust_to_weight": (1.0, 20.0, "(ratio)"),
    "translational_drag_n_s_m": (0.0, 100.0, "N s/m"),
    "rotational_drag_n_m_s": (0.0, 100.0, "N m s"),
    "rotor_inertia_kg_m2": (0.0, 1.0, "kg m^2"),
    "motor_time_constant_s": (0.0, 1.0, "s"),
}
#: Every number a gains file may hold (per loop; A, J, Q, eps per axis).
GAINS_RANGES: dict[str, tuple[float, float, str]] = {
    "A": (1e-3, 1000.0, "1/s"),
    "J": (0.0, 1000.0, "1/s"),
    "Q": (0.0, 1000.0, "1/s"),
    "eps": (0.0, 1000.0, "(per loop)"),
    "delta": (1e-3, 1000.0, "(per loop)"),
    "loop_delay_max_s": (0.001, 10.0, "s"),
}


def _num(doc: Document, d: Any, key: str, ranges: dict[str, tuple[float, float, str]],
         keypath: tuple[str, ...] = (), *, default: float | None = None,
         strict_min: bool = False) -> float:
    lo, hi, _ = ranges[key]
    return get_number(doc, d, key, keypath, default=default, minimum=lo, maximum=hi,
                      strict_min=strict_min)


def _vec(doc: Document, d: Any, key: str, ranges: dict[str, tuple[float, float, str]],
         keypath: tuple[str, ...] = (), *, default: tuple[float, ...] | None = None,
         scalar_ok: bool = True) -> Vec3:
    lo, hi, _ = ranges[key]
    return _vec3(get_vector(doc, d, key, keypath, default=default, minimum=lo, maximum=hi,
                            scalar_ok=scalar_ok))


_AIRFRAME_KEYS = {
    "type", "version", "name", "geometry", "mass_kg", "arm_length_m", "inertia_kg_m2",
    "gravity_m_s2", "thrust_coeff_n_s2", "drag_coeff_n_m_s2", "rotor_speed_min_rad_s",
    "rotor_speed_max_rad_s", "thrust_to_weight", "translational_drag_n_s_m",
    "rotational_drag_n_m_s", "rotor_inertia_kg_m2", "motor_time_constant_s",
}


def airframe_from_document(doc: Document) -> Airframe:
    d = doc.data
    reject_unknown(doc, d, _AIRFRAME_KEYS)
    geometry = d.get("geometry", "plus")
    if geometry not in ("plus", "x"):
        raise doc.error(("geometry",), f"must be 'plus' or 'x', got {geometry!r}")
    R = AIRFRAME_RANGES
    mass = _num(doc, d, "mass_kg", R)
    g = _num(doc, d, "gravity_m_s2", R)
    kt = _num(doc, d, "thrust_coeff_n_s2", R)
    if "rotor_speed_max_rad_s" in d and "thrust_to_weight" in d:
        raise doc.error(("thrust_to_weight",),
                        "give rotor_speed_max_rad_s or thrust_to_weight, not both")
    if "rotor_speed_max_rad_s" in d:
        omax = _num(doc, d, "rotor_speed_max_rad_s", R)
    else:
        tw = _num(doc, d, "thrust_to_weight", R, default=2.0, strict_min=True)
        omax = math.sqrt(tw * mass * g / (4.0 * kt))
    omin = _num(doc, d, "rotor_speed_min_rad_s", R, default=0.0)
    if omin >= omax:
        raise doc.error(("rotor_speed_min_rad_s",), "must be below the maximum rotor speed")
    if 4 * kt * omax**2 <= mass * g:
        raise doc.error(("rotor_speed_max_rad_s",), "thrust-to-weight <= 1: cannot hover")
    name = get_text(doc, d, "name", default=Path(doc.path).stem or "airframe")
    return Airframe(
        name=name,
        geometry=geometry,
        mass_kg=mass,
        arm_length_m=_num(doc, d, "arm_length_m", R),
        inertia_kg_m2=_vec(doc, d, "inertia_kg_m2", R, scalar_ok=False),
        gravity_m_s2=g,
        thrust_coeff_n_s2=kt,
        drag_coeff_n_m_s2=_num(doc, d, "drag_coeff_n_m_s2", R),
        rotor_speed_min_rad_s=omin,
        rotor_speed_max_rad_s=omax,
        translational_drag_n_s_m=_vec(doc, d, "translational_drag_n_s_m", R,
                                      default=(0, 0, 0)),
        rotational_drag_n_m_s=_vec(doc, d, "rotational_drag_n_m_s", R, default=(0, 0, 0)),
        rotor_inertia_kg_m2=_num(doc, d, "rotor_inertia_kg_m2", R, default=0.0),
        motor_time_constant_s=_num(doc, d, "motor_time_constant_s", R, default=0.0),
    )


_LOOP_KEYS = {"A", "J", "Q", "eps", "delta", "sat_mode", "textbook_cross_term"}


def _loop_from(doc: Document, key: str) -> LoopGains:
    mapping = get_section(doc, key, _LOOP_KEYS, required=True)
    sat_mode = mapping.get("sat_mode", "axis")
    if sat_mode not in ("axis", "norm"):
        raise doc.error((key, "sat_mode"), f"must be 'axis' or 'norm', got {sat_mode!r}")
    cross = mapping.get("textbook_cross_term", False)
    if not isinstance(cross, bool):
        raise doc.error((key, "textbook_cross_term"), "must be true or false")
    R = GAINS_RANGES
    return LoopGains(
        A=_vec(doc, mapping, "A", R, (key,)),
        J=_vec(doc, mapping, "J", R, (key,)),
        Q=_vec(doc, mapping, "Q", R, (key,)),
        eps=_vec(doc, mapping, "eps", R, (key,)),
        delta=_num(doc, mapping, "delta", R, (key,)),
        sat_mode=sat_mode,
        textbook_cross_term=cross,
    )


def gains_from_document(doc: Document) -> Gains:
    d = doc.data
    reject_unknown(doc, d, {"type", "version", "name", "translational", "rotational", "notes",
                            "loop_delay_max_s"})
    notes = d.get("notes", {}) or {}
    if not isinstance(notes, dict):
        raise doc.error(("notes",), "must be a mapping of strings")
    return Gains(
        name=get_text(doc, d, "name", default=Path(doc.path).stem or "gains"),
        translational=_loop_from(doc, "translational"),
        rotational=_loop_from(doc, "rotational"),
        notes={str(k): str(v) for k, v in notes.items()},
        loop_delay_max_s=(_num(doc, d, "loop_delay_max_s", GAINS_RANGES)
                          if "loop_delay_max_s" in d else None),
    )


def _vec3(values: tuple[float, ...]) -> Vec3:
    return (values[0], values[1], values[2])


def _resolve(path: str | Path) -> Path:
    """A bare name like ``paper`` means ``configs/airframe_paper.yaml`` etc. (see loaders)."""
    return Path(path)


def load_airframe(path: str | Path = CONFIG_DIR / "airframe_paper.yaml") -> Airframe:
    """Load an ``type: airframe`` YAML file into an :class:`Airframe`."""
    doc = load_document(_resolve(path), "airframe")
    try:
        return airframe_from_document(doc)
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(str(exc), file=str(path)) from None


def load_gains(path: str | Path = CONFIG_DIR / "gains_paper.yaml") -> Gains:
    """Load an ``type: gains`` YAML file into :class:`Gains`."""
    doc = load_document(_resolve(path), "gains")
    try:
        return gains_from_document(doc)
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(str(exc), file=str(path)) from None
