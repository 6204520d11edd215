"""YAML documents that describe themselves (``type:`` and ``version:``), with line numbers.

``load_document`` reads a file with ``yaml.safe_load`` semantics and keeps, for every key
path, the line it stands on, so that a bad value is reported as ``file:line: key: why``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError

KeyPath = tuple[str | int, ...]


@dataclass(frozen=True)
class Document:
    """A parsed YAML mapping plus the source line of every key path (1-based)."""

    path: str
    data: dict[str, Any]
    lines: dict[KeyPath, int] = field(default_factory=dict)
    error_type: type[ConfigError] = ConfigError

    def line_of(self, keypath: KeyPath) -> int | None:
        """The line of ``keypath``, or of its nearest parent that has one."""
        kp = tuple(keypath)
        while kp:
            if kp in self.lines:
                return self.lines[kp]
            kp = kp[:-1]
        return None

    def error(self, keypath: KeyPath, message: str) -> ConfigError:
        """Build the one-line error for ``keypath`` (``a.b[2].c`` style key name)."""
        return self.error_type(message, file=self.path, line=self.line_of(keypath),
                               key=format_keypath(keypath))


def format_keypath(keypath: Iterable[str | int]) -> str:
    out = ""
    for part in keypath:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _walk(node: yaml.Node, prefix: KeyPath, lines: dict[KeyPath, int]) -> None:
    if isinstance(node, yaml.MappingNode):
        for knode, vnode in node.value:
            key = knode.value
            kp = (*prefix, key)
            lines[kp] = knode.start_mark.line + 1
            _walk(vnode, kp, lines)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            kp = (*prefix, i)
            lines[kp] = item.start_mark.line + 1
            _walk(item, kp, lines)


def parse_text(text: str, path: str, *, error_type: type[ConfigError] = ConfigError) -> Document:
    """Parse YAML text into a :class:`Document` (a mapping at the top is required)."""
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        data = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        line = mark.line + 1 if mark is not None else None
        raise error_type(f"not valid YAML: {exc.problem}", file=path, line=line) from None
    except yaml.YAMLError as exc:
        raise error_type(f"not valid YAML: {exc}", file=path) from None
    if not isinstance(data, dict):
        raise error_type("the file must hold a YAML mapping (key: value lines)", file=path)
    lines: dict[KeyPath, int] = {}
    if node is not None:
        _walk(node, (), lines)
    return Document(path=path, data=data, lines=lines, error_type=error_type)


def read_text_file(path: str | Path, error_type: type[ConfigError] = ConfigError) -> str:
    """A UTF-8 text file's content; ``error_type`` naming the file if it cannot be read."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error_type("file not found", file=str(path)) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error_type(f"cannot read file: {exc}", file=str(path)) from None


def load_document(path: str | Path, expected_type: str, versions: Iterable[int] = (1,), *,
                  error_type: type[ConfigError] = ConfigError) -> Document:
    """Read ``path`` and check its ``type:`` and ``version:`` header."""
    p = str(path)
    doc = parse_text(read_text_file(path, error_type), p, error_type=error_type)
    check_header(doc, expected_type, versions)
    return doc


def check_header(doc: Document, expected_type: str, versions: Iterable[int]) -> None:
    vs = tuple(versions)
    if "type" not in doc.data:
        raise doc.error_type(f"missing 'type: {expected_type}' at the top", file=doc.path,
                             line=1, key="type")
    if doc.data["type"] != expected_type:
        raise doc.error(("type",), f"expected type '{expected_type}', found "
                        f"'{doc.data['type']}'")
    if "version" not in doc.data:
        raise doc.error_type(f"missing 'version:' (supported: {', '.join(map(str, vs))})",
                             file=doc.path, line=1, key="version")
    if doc.data["version"] not in vs:
        raise doc.error(("version",), f"unsupported version {doc.data['version']!r} "
                        f"(supported: {', '.join(map(str, vs))})")


def reject_unknown(doc: Document, mapping: Mapping[str, Any], allowed: Iterable[str],
                   keypath: KeyPath = ()) -> None:
    """Raise on the first key of ``mapping`` not in ``allowed``, naming it and its line."""
    allowed_set = set(allowed)
    for key in mapping:
        if key not in allowed_set:
            hint = ", ".join(sorted(allowed_set))
            raise doc.error((*keypath, key), f"unknown key (allowed: {hint})")


def get_number(doc: Document, mapping: Mapping[str, Any], key: str, keypath: KeyPath = (), *,
               default: float | None = None, minimum: float | None = None,
               maximum: float | None = None, strict_min: bool = False) -> float:
    """A finite number at ``mapping[key]`` within bounds, else a one-line error."""
    kp = (*keypath, key)
    if key not in mapping:
        if default is None:
            raise doc.error(kp, "missing required value")
        return float(default)
    value = mapping[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise doc.error(kp, f"must be a number, got {value!r}")
    v = float(value)
    if v != v or v in (float("inf"), float("-inf")):
        raise doc.error(kp, "must be finite")
    if minimum is not None and (v <= minimum if strict_min else v < minimum):
        op = ">" if strict_min else ">="
        raise doc.error(kp, f"must be {op} {minimum:g}, got {v:g}")
    if maximum is not None and v > maximum:
        raise doc.error(kp, f"must be <= {maximum:g}, got {v:g}")
    return v


def get_vector(doc: Document, mapping: Mapping[str, Any], key: str, keypath: KeyPath = (), *,
               length: int = 3, default: Iterable[float] | None = None,
               minimum: float | None = None, strict_min: bool = False,
               scalar_ok: bool = True) -> tuple[float, ...]:
    """A list of ``length`` finite numbers (or one number repeated, if ``scalar_ok``)."""
    kp = (*keypath, key)
    if key not in mapping:
        if default is None:
            raise doc.error(kp, "missing required value")
        return tuple(float(x) for x in default)
    value = mapping[key]
    if scalar_ok and isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value] * length
    if not isinstance(value, list) or len(value) != length:
        raise doc.error(kp, f"must be a list of {length} numbers"
                        + (" or one number" if scalar_ok else ""))
    out = []
    for i, item in enumerate(value):
        out.append(get_number(doc, {str(i): item}, str(i), kp, minimum=minimum,
                              strict_min=strict_min))
    return tuple(out)
