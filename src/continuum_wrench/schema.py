"""Small schema checks for TOML configuration tables, shared by every layer.

Configuration is data (DESIGN.md): units live in key names (``length_m``, ``force_limit_n``),
unknown keys are rejected by name (with the closest known key as a hint, which catches a
wrong unit such as ``length_mm``), and every value is type- and range-checked here so that
the code behind it can trust it.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from continuum_wrench.errors import (
    BadValueError,
    ConfigError,
    MissingKeyError,
    UnknownKeyError,
    unreadable,
)

__all__ = [
    "boolean",
    "check_keys",
    "load_toml",
    "loads_toml",
    "number",
    "show",
    "string",
    "vector",
]

_NUMBER = (int, float)
T = TypeVar("T")


def load_toml(path: str | Path, what: str) -> dict[str, Any]:
    """Read a TOML file; a missing, unreadable or unparsable file is a ConfigError naming it
    (also for what tomllib raises besides TOMLDecodeError: text that is not UTF-8, an
    integer of more than 4300 digits, nesting too deep for the parser)."""
    return read_toml(path, what)[0]


def read_toml(path: str | Path, what: str) -> tuple[dict[str, Any], str]:
    """:func:`load_toml` that also hands back the file's text (for a plan kept verbatim)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(unreadable(exc, what, p)) from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{what} file {p} is not valid TOML: not UTF-8 text ({exc})") from exc
    return loads_toml(text, f"{what} file {p}"), text


def load_document(
    path: str | Path | None,
    what: str,
    default_text: str,
    parse: Callable[[dict[str, Any], str, str], T],
) -> T:
    """``parse(table, source, text)`` of the TOML file at ``path``, or of ``default_text``
    when there is none: a plan (bench, scan) that keeps its own text. ``source`` names
    where it came from, ``"{what} {path}"`` or ``"default {what}"``."""
    if path is None:
        source = f"default {what}"
        return parse(loads_toml(default_text, source), source, default_text)
    data, text = read_toml(path, what)
    return parse(data, f"{what} {path}", text)


def loads_toml(text: str, what: str) -> dict[str, Any]:
    """Parse TOML text; anything the parser refuses is a BadValueError naming ``what``."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BadValueError(f"{what} is not valid TOML: {exc}") from exc
    except RecursionError as exc:
        raise BadValueError(f"{what} is not valid TOML: nested too deeply") from exc
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise BadValueError(f"{what} is not valid TOML: {exc}") from exc


def show(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, for one-line error messages."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _float(value: int | float) -> float:
    """float(value); an integer too large for a binary64 is infinite (refused as such)."""
    try:
        return float(value)
    except OverflowError:
        return math.inf if value > 0 else -math.inf


def _unit_hint(key: str, known: list[str]) -> str:
    stem = key.rsplit("_", 1)[0]
    same_stem = [k for k in known if k.rsplit("_", 1)[0] == stem]
    close = same_stem or difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if not close:
        return f"known keys: {', '.join(sorted(known))}"
    return f"did you mean {close[0]!r}? (units are part of the key name)"


def check_keys(
    table: Mapping[str, Any],
    where: str,
    required: tuple[str, ...],
    optional: tuple[str, ...] = (),
) -> None:
    """Reject unknown keys and report missing ones, naming the table they belong to."""
    if not isinstance(table, Mapping):
        raise BadValueError(f"{where} must be a table, got {type(table).__name__}")
    known = list(required) + list(optional)
    for key in table:
        if key not in known:
            raise UnknownKeyError(f"unknown key {key!r} in {where}; {_unit_hint(key, known)}")
    for key in required:
        if key not in table:
            raise MissingKeyError(f"missing key {key!r} in {where}")


def number(
    table: Mapping[str, Any],
    key: str,
    where: str,
    default: float | None = None,
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    hint: str = "",
) -> float:
    """A finite number from ``table[key]`` within [lo, hi] (or (lo, hi] with lo_open)."""
    if key not in table:
        if default is None:
            raise MissingKeyError(f"missing key {key!r} in {where}")
        return float(default)
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, _NUMBER):
        raise BadValueError(f"{where}.{key} must be a number, got {show(value)}")
    value = _float(value)
    if not math.isfinite(value):
        raise BadValueError(f"{where}.{key} must be finite, got {show(value)}")
    below = value <= lo if lo_open else value < lo
    if below or value > hi:
        span = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"
        extra = f"; {hint}" if hint else ""
        raise BadValueError(f"{where}.{key} = {value:g} is outside {span}{extra}")
    return value


def boolean(table: Mapping[str, Any], key: str, where: str, default: bool) -> bool:
    """A boolean from ``table[key]``."""
    value = table.get(key, default)
    if not isinstance(value, bool):
        raise BadValueError(f"{where}.{key} must be true or false, got {show(value)}")
    return value


def string(table: Mapping[str, Any], key: str, where: str, default: str) -> str:
    """A string from ``table[key]``."""
    value = table.get(key, default)
    if not isinstance(value, str):
        raise BadValueError(f"{where}.{key} must be a string, got {show(value)}")
    return value


def vector(
    table: Mapping[str, Any], key: str, where: str, length: int, default: tuple[float, ...]
) -> tuple[float, ...]:
    """A list of ``length`` finite numbers from ``table[key]``."""
    value = table.get(key, list(default))
    if not isinstance(value, list) or len(value) != length:
        raise BadValueError(f"{where}.{key} must be a list of {length} numbers, got {show(value)}")
    out = []
    for i, item in enumerate(value):
        if (
            isinstance(item, bool)
            or not isinstance(item, _NUMBER)
            or not math.isfinite(_float(item))
        ):
            raise BadValueError(f"{where}.{key}[{i}] must be a finite number, got {show(item)}")
        out.append(float(item))
    return tuple(out)
