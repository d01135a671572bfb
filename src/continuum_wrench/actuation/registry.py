"""Backends chosen by URL.

==========================================  ==============================================
``can://socketcan/can0?bitrate=1000000``    CAN via SocketCAN (``&fd=1&data_bitrate=5e6``)
``can://virtual/<channel>``                 python-can's in-process virtual bus
``serial:///dev/ttyACM0?baud=1000000``      bench controller board on a serial port
``sim://``                                  simulated devices on a virtual CAN bus
``sim+serial://``                           simulated board behind a pseudo-terminal
==========================================  ==============================================

Common query keys: ``segments`` (n, default 3), ``node_offset`` (CAN id offset),
``clock`` (``real``, the default; ``virtual`` or ``paced`` for a simulated board served
on its own, ``sim serve --serial --clock virtual``: the host grants its ticks). The
simulated schemes are provided by ``continuum_wrench.sim_backend`` and looked up lazily by
name (this layer never imports the simulator); extra keyword arguments of
:func:`open_backend` are passed to their factories. Unknown scheme or missing parts ->
BackendUnavailableError naming the fix.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from typing import Any
from urllib.parse import parse_qs, urlsplit

from continuum_wrench.actuation.backend import Backend, BackendConfig
from continuum_wrench.errors import BackendUnavailableError, BadValueError

__all__ = [
    "SCHEMES",
    "SIMULATED_SCHEMES",
    "is_simulated",
    "open_backend",
    "parse_query",
    "register_scheme",
    "url_segments",
]

BackendFactory = Callable[..., Backend]

#: scheme -> factory, or "module:function" resolved on first use.
SCHEMES: dict[str, BackendFactory | str] = {
    "sim": "continuum_wrench.sim_backend.devices.backends:sim_can_backend",
    "sim+serial": "continuum_wrench.sim_backend.devices.backends:sim_serial_backend",
}


#: the schemes whose devices are simulated (registered with ``simulated=True``): a scenario
#: applies to them, and moving them needs no ``--enable-motion``
SIMULATED_SCHEMES: set[str] = {"sim", "sim+serial"}


def register_scheme(scheme: str, factory: BackendFactory | str, *, simulated: bool = False) -> None:
    """Add or replace a URL scheme; the factory gets ``(url, query, **options)``.
    ``simulated``: its devices are simulated (its backends implement ``Simulated``)."""
    SCHEMES[scheme] = factory
    if simulated:
        SIMULATED_SCHEMES.add(scheme)
    else:
        SIMULATED_SCHEMES.discard(scheme)


def is_simulated(url: str) -> bool:
    """Whether ``url``'s scheme was registered as simulated (before any backend is built)."""
    return isinstance(url, str) and urlsplit(url).scheme in SIMULATED_SCHEMES


def parse_query(query: str) -> dict[str, str]:
    """``a=1&b=2`` -> {"a": "1", "b": "2"} (the last value wins)."""
    return {k: v[-1] for k, v in parse_qs(query, keep_blank_values=True).items()}


def _int(q: dict[str, str], key: str, default: int) -> int:
    if key not in q:
        return default
    text = q.pop(key)
    try:
        value = float(text)
    except ValueError as exc:
        raise BadValueError(f"URL query {key}={text!r} is not a number") from exc
    if not math.isfinite(value) or value < 0 or value != int(value):
        raise BadValueError(f"URL query {key}={text!r} must be a whole number >= 0")
    return int(value)


def url_segments(url: str, default: int = 3) -> int:
    """The ``segments`` query value of a backend URL (a typed error naming it if bad)."""
    q = parse_query(urlsplit(url).query)
    try:
        return _int(q, "segments", default)
    except BadValueError as exc:
        raise BadValueError(f"{url}: {exc}") from exc


def _check_slashes(url: str, scheme: str) -> None:
    """``scheme://...``: ``sim:``, ``sim:/`` or ``serial:/dev/x`` are typos, not defaults."""
    if not url.lower().startswith(f"{scheme}://"):
        raise BadValueError(f"malformed backend URL {url!r}: it must start with {scheme}://")


def _bool(q: dict[str, str], key: str) -> bool:
    return q.pop(key, "0").lower() in ("1", "true", "yes", "on")


def _config(q: dict[str, str], options: dict[str, Any]) -> BackendConfig:
    n = _int(q, "segments", 3)
    config = options.pop("config", None)
    if config is None:
        return BackendConfig(n_segments=n)
    return config


def _reject_unknown(url: str, q: dict[str, str]) -> None:
    if q:
        raise BadValueError(f"{url}: unknown URL query key(s) {sorted(q)}")


def _on_clock(url: str, backend: Backend, clock: str) -> Backend:
    """``clock=virtual|paced`` on a hardware URL: the board is a simulated one served on
    its own (``sim serve --clock virtual``), run in lockstep by this host."""
    try:
        backend.use_clock(clock)
    except BadValueError as exc:
        raise BadValueError(f"{url}: {exc}") from exc
    if clock != "real":
        backend.url = f"{backend.url}{'&' if '?' in backend.url else '?'}clock={clock}"
    return backend


def open_backend(url: str, **options: Any) -> Backend:
    """The backend for ``url`` (not yet opened: ``async with open_backend(url) as b``)."""
    if not isinstance(url, str) or not url:
        raise BadValueError(f"a backend URL is needed (e.g. sim://), got {url!r}")
    parts = urlsplit(url)
    scheme = parts.scheme
    q = parse_query(parts.query)
    if scheme in ("can", "serial") or scheme in SCHEMES:
        _check_slashes(url, scheme)
    if scheme == "can":
        from continuum_wrench.actuation.can_backend import CanBackend

        interface = parts.netloc
        channel = parts.path.lstrip("/")
        if not interface or not channel:
            raise BackendUnavailableError(
                f"{url}: a CAN URL names the interface and channel, e.g. "
                "can://socketcan/can0 or can://virtual/robot"
            )
        config = _config(q, options)
        kw = {
            "bitrate": _int(q, "bitrate", 1_000_000),
            "fd": _bool(q, "fd"),
            "data_bitrate": _int(q, "data_bitrate", 5_000_000),
            "id_offset": _int(q, "node_offset", 0),
        }
        clock = q.pop("clock", "real").lower()
        _reject_unknown(url, q)
        return _on_clock(url, CanBackend(interface, channel, config=config, **kw, **options), clock)
    if scheme == "serial":
        from continuum_wrench.actuation.serial_backend import SerialBackend

        port = parts.path
        if parts.netloc:
            raise BadValueError(
                f"malformed serial URL {url!r}: the port is a path, e.g. serial:///dev/ttyACM0"
            )
        if not port:
            raise BackendUnavailableError(f"{url}: name the port, e.g. serial:///dev/ttyACM0")
        config = _config(q, options)
        baud = _int(q, "baud", 1_000_000)
        clock = q.pop("clock", "real").lower()
        _reject_unknown(url, q)
        return _on_clock(url, SerialBackend(port, baud=baud, config=config, **options), clock)
    factory = SCHEMES.get(scheme)
    if factory is None:
        known = ", ".join(sorted({"can", "serial", *SCHEMES}))
        raise BackendUnavailableError(
            f"unknown backend scheme {scheme!r} in {url!r}; use one of: {known} "
            "(e.g. can://socketcan/can0, serial:///dev/ttyACM0?baud=1000000, sim://)"
        )
    if isinstance(factory, str):
        mod_name, _, fn_name = factory.partition(":")
        try:
            factory = getattr(importlib.import_module(mod_name), fn_name)
        except (ImportError, AttributeError) as exc:
            raise BackendUnavailableError(
                f"{url}: the {scheme!r} backend ({factory}) is not installed: {exc}"
            ) from exc
    return factory(url, q, **options)  # type: ignore[operator]
