"""YAML documents that describe themselves (``type:`` and ``version:``), with line numbers.

``load_document`` reads a file (:func:`ibsmc_offboard.fileio.read_text`: a regular file
of at most :data:`~ibsmc_offboard.fileio.MAX_YAML_BYTES`) and parses it once, with
``yaml.safe_load`` semantics and three rules more, the same for missions and configs:

* **no aliases** (``*name``): a 475-byte "billion laughs" document expands to gigabytes;
  none of the project's files needs one;
* **nesting at most** :data:`MAX_DEPTH` **levels** (PyYAML composes recursively: 50,000
  levels would end in a ``RecursionError``);
* **no duplicate keys** in any mapping (PyYAML keeps the last one silently).

It keeps, for every key path, the line it stands on, so that a bad value is reported as
``file:line: key: why``. Numbers are taken by :func:`get_number`: finite, of a sane size
(a 400-digit integer is refused, not an ``OverflowError``) and within the key's range.
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError
from .fileio import MAX_YAML_BYTES, read_text

#: Deepest nesting of mappings and lists accepted (the project's files use 4).
MAX_DEPTH = 32
#: Longest integer accepted, in digits (no value of the project's files needs more than a
#: few; CPython refuses to convert more than 4,300).
MAX_INT_DIGITS = 400
_LOOKS_NUMERIC = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")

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
        """Build the one-line error for ``keypath`` (``a.b[2].c`` style key name), at the
        line of the key or its nearest parent (line 1 when none has one)."""
        return self.error_type(message, file=self.path, line=self.line_of(keypath) or 1,
                               key=format_keypath(keypath))


def format_keypath(keypath: Iterable[str | int]) -> str:
    out = ""
    for part in keypath:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


class _BoundedLoader(yaml.SafeLoader):
    """SafeLoader that refuses aliases and nesting deeper than :data:`MAX_DEPTH`."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(  # type: ignore[override]  # (types-PyYAML 6.0.12.20261223: -> Node)
            self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(
                None, None, "aliases (*name) are not accepted: write the value out",
                event.start_mark)
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                event = self.peek_event()
                raise yaml.composer.ComposerError(
                    None, None, f"nested more than {MAX_DEPTH} levels deep",
                    event.start_mark)
            return super().compose_node(parent, index)  # type: ignore[no-any-return]
        finally:
            self._depth -= 1

    def construct_object(self, node: yaml.Node, deep: bool = False) -> Any:
        """PyYAML's, but a scalar its constructor cannot build (``2001-13-45``,
        ``!!float abc``, ``!!timestamp x``: a bare ``ValueError`` or ``AttributeError``
        from inside PyYAML) refused as YAML at its line."""
        try:
            return super().construct_object(node, deep)
        except yaml.YAMLError:
            raise
        except (ValueError, TypeError, AttributeError, OverflowError, IndexError) as exc:
            what = str(exc).splitlines()[0][:80] if str(exc) else type(exc).__name__
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read the value as {node.tag.rsplit(':', 1)[-1]} "
                f"({what})", node.start_mark) from None

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int:
        """PyYAML's integer, but one of more than :data:`MAX_INT_DIGITS` digits refused at
        its line: ``int()`` of a longer text raises a bare ``ValueError`` (CPython's
        integer-to-string limit, 4,300 digits) that names nothing."""
        digits = sum(ch.isdigit() for ch in str(node.value))
        if digits > MAX_INT_DIGITS:
            raise yaml.constructor.ConstructorError(
                None, None, f"an integer of {digits} digits (at most {MAX_INT_DIGITS})",
                node.start_mark)
        return super().construct_yaml_int(node)  # type: ignore[no-any-return]


_BoundedLoader.add_constructor("tag:yaml.org,2002:int", _BoundedLoader.construct_yaml_int)


def _walk(loader: _BoundedLoader, node: yaml.Node, prefix: KeyPath,
          lines: dict[KeyPath, int], path: str, error_type: type[ConfigError]) -> None:
    """Record each key path's line; refuse a key given twice in one mapping."""
    if isinstance(node, yaml.MappingNode):
        seen: dict[Any, int] = {}
        for knode, vnode in node.value:
            line = knode.start_mark.line + 1
            if not isinstance(knode, yaml.ScalarNode):    # [1, 2]: x, ? {a: 1} : x
                raise error_type("a key must be a plain name, not a list or a mapping",
                                 file=path, line=line,
                                 key=format_keypath(prefix) if prefix else None)
            key = knode.value
            kp = (*prefix, key)
            ident = loader.construct_object(knode, deep=True)
            try:
                first = seen.get(ident)
            except TypeError:           # an unhashable key: the constructor says so
                first = None
            if first is not None:
                raise error_type(f"duplicate key (first at line {first})", file=path,
                                 line=line, key=format_keypath(kp))
            with contextlib.suppress(TypeError):
                seen[ident] = line
            lines[kp] = line
            _walk(loader, vnode, kp, lines, path, error_type)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            kp = (*prefix, i)
            lines[kp] = item.start_mark.line + 1
            _walk(loader, item, kp, lines, path, error_type)


def parse_text(text: str, path: str, *, error_type: type[ConfigError] = ConfigError) -> Document:
    """Parse YAML text once into a :class:`Document` (a mapping at the top is required);
    aliases, deep nesting and duplicate keys refused (module docstring)."""
    try:
        loader = _BoundedLoader(text)
    except yaml.reader.ReaderError as exc:    # a control character: refused at once
        at = text.count("\n", 0, max(0, exc.position)) + 1
        raise error_type(f"not valid YAML: character #x{exc.character:04x} is not allowed "
                         "(a control character)", file=path, line=at) from None
    lines: dict[KeyPath, int] = {}
    try:
        node = loader.get_single_node()
        if node is not None:
            _walk(loader, node, (), lines, path, error_type)
        data = loader.construct_document(node) if node is not None else None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        line = mark.line + 1 if mark is not None else None
        if isinstance(exc, yaml.constructor.ConstructorError) and line is not None:
            # a value refused while built: name the key that stands on its line
            keys = [kp for kp, ln in lines.items() if ln == line]
            common = keys[0] if keys else ()
            for kp in keys[1:]:       # several on the line ([1, 2]): what they share
                n = 0
                while n < min(len(kp), len(common)) and kp[n] == common[n]:
                    n += 1
                common = common[:n]
            if common:
                raise error_type(f"{exc.problem}", file=path, line=line,
                                 key=format_keypath(common)) from None
        raise error_type(f"not valid YAML: {exc.problem}", file=path, line=line) from None
    except yaml.YAMLError as exc:
        raise error_type(f"not valid YAML: {' '.join(str(exc).split())}", file=path) from None
    except RecursionError:
        raise error_type("not valid YAML: nested too deeply", file=path) from None
    finally:
        loader.dispose()
    if not isinstance(data, dict):
        raise error_type("the file must hold a YAML mapping (key: value lines)", file=path)
    return Document(path=path, data=data, lines=lines, error_type=error_type)


def read_text_file(path: str | Path, error_type: type[ConfigError] = ConfigError) -> str:
    """A YAML file's text, read by the project's one file rule (regular file, at most
    :data:`~ibsmc_offboard.fileio.MAX_YAML_BYTES`, UTF-8); ``error_type`` naming it."""
    return read_text(path, max_bytes=MAX_YAML_BYTES, what="YAML file", error_type=error_type)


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
    version = doc.data.get("version")
    if "version" in doc.data and (isinstance(version, bool) or not isinstance(version, int)):
        # True == 1 and 1.0 == 1 in Python: the schema's version is the integer
        raise doc.error(("version",), f"must be an integer, got {_short(version)}")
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


def get_section(doc: Document, key: str, allowed: Iterable[str], *, required: bool = False
                ) -> dict[str, Any]:
    """The mapping under the top-level ``key``, its keys checked against ``allowed``;
    ``{}`` when the key is absent (unless ``required``) or empty."""
    allowed_set = set(allowed)
    if key not in doc.data:
        if required:
            raise doc.error((key,), f"missing required section (keys: "
                            f"{', '.join(sorted(allowed_set))})")
        return {}
    value = doc.data[key]
    if value is None:
        value = {}
    if not isinstance(value, dict):
        raise doc.error((key,), "must be a mapping (key: value lines)")
    reject_unknown(doc, value, allowed_set, (key,))
    return value


def get_text(doc: Document, mapping: Mapping[str, Any], key: str, keypath: KeyPath = (), *,
             default: str) -> str:
    """A non-empty string at ``mapping[key]`` (``default`` when absent), stripped."""
    value = mapping.get(key, default)
    if not isinstance(value, str) or not value.strip():
        raise doc.error((*keypath, key), f"must be a non-empty string, got {value!r}")
    return value.strip()


def get_ranged(doc: Document, mapping: Mapping[str, Any], key: str,
               ranges: Mapping[str, tuple[float, float, str]], keypath: KeyPath = (), *,
               default: float | None = None, minimum: float | None = None,
               maximum: float | None = None, strict_min: bool = False) -> float:
    """:func:`get_number`, then within the key's range in ``ranges`` (key -> (lowest,
    highest, unit)): a value outside is refused naming the range and its unit."""
    v = get_number(doc, mapping, key, keypath, default=default, minimum=minimum,
                   maximum=maximum, strict_min=strict_min)
    lo, hi, unit = ranges[key]
    if not lo <= v <= hi:
        raise doc.error((*keypath, key), f"{v:g} {unit} is outside the range "
                        f"{lo:g}..{hi:g} {unit} of {key}")
    return v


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
    if isinstance(value, str) and len(value) < 64 and _LOOKS_NUMERIC.match(value.strip()):
        # YAML 1.1 (PyYAML) reads 1e-3 as text: say so rather than "not a number"
        raise doc.error(kp, f"must be a number, got the text {value!r} (YAML reads "
                        "exponents without a decimal point as text: write e.g. 1.0e-3)")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise doc.error(kp, f"must be a number, got {_short(value)}")
    try:
        v = float(value)
    except OverflowError:               # an integer of hundreds of digits
        raise doc.error(kp, f"must be a number of sane size, got an integer of "
                        f"{len(str(abs(value)))} digits") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise doc.error(kp, "must be finite")
    if minimum is not None and (v <= minimum if strict_min else v < minimum):
        op = ">" if strict_min else ">="
        raise doc.error(kp, f"must be {op} {minimum:g}, got {v:g}")
    if maximum is not None and v > maximum:
        raise doc.error(kp, f"must be <= {maximum:g}, got {v:g}")
    return v


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def get_vector(doc: Document, mapping: Mapping[str, Any], key: str, keypath: KeyPath = (), *,
               length: int = 3, default: Iterable[float] | None = None,
               minimum: float | None = None, maximum: float | None = None,
               strict_min: bool = False, scalar_ok: bool = True) -> tuple[float, ...]:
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
                              maximum=maximum, strict_min=strict_min))
    return tuple(out)
