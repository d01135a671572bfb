"""A live Foxglove view: the recorded topics served over foxglove-sdk's WebSocket server.

``run --foxglove [HOST:]PORT`` (and ``teleop``) serve the same topics, ROS 2 schemas
(``ros2msg``) and CDR bytes as the recording, TF included, so Foxglove's panels (plots,
3D with /tf and /robot/markers, the log) open on the live robot as on a file. The server
binds to loopback (127.0.0.1:8765) unless an address is given.

The SDK encodes nothing for us: each record is packed by its topic class (``cdr_pack``, or
the generic rosbags encoder for the few without one), in a child process
(:func:`foxglove_view_in_child`), so neither the encoding nor the server's work costs the
acquisition loop; per-sample topics are thinned to ``rate_hz`` before they cross. The
latched /tf_static is sent again every second for viewers that connect late.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from continuum_wrench.errors import InputError
from continuum_wrench.logging.cdr_generic import record_encoder
from continuum_wrench.logging.mcap_format import channel_metadata
from continuum_wrench.logging.topics import RECORD_TYPES, TOPICS, Event, LoadCellTare, TfStatic

__all__ = [
    "DEFAULT_ADDRESS",
    "FOXGLOVE_EXTRA_HINT",
    "FoxgloveSink",
    "foxglove_view_in_child",
    "parse_address",
]

DEFAULT_ADDRESS = ("127.0.0.1", 8765)
FOXGLOVE_EXTRA_HINT = "pip install 'foxglove-sdk>=0.30,<0.31'"
#: the per-sample topics reach the view at most this often (a plot needs no 1 kHz)
DEFAULT_RATE_HZ = 200.0
#: /tf_static again this often, for viewers that connect after the first sample
STATIC_REPEAT_S = 1.0


def parse_address(text: str) -> tuple[str, int]:
    """``PORT``, ``HOST:PORT`` or ``[V6]:PORT`` -> (host, port); loopback unless a host is
    given. InputError names what is wrong."""
    text = text.strip()
    host, port_text = DEFAULT_ADDRESS[0], text
    if text.startswith("["):
        end = text.find("]")
        if end < 0 or text[end + 1 : end + 2] != ":":
            raise InputError(f"--foxglove {text!r}: write an IPv6 address as [ADDR]:PORT")
        host, port_text = text[1:end], text[end + 2 :]
    elif ":" in text:
        host, _, port_text = text.rpartition(":")
    try:
        port = int(port_text)
    except ValueError:
        raise InputError(f"--foxglove {text!r}: the port must be a number") from None
    if not 0 <= port <= 65535 or not host:
        raise InputError(f"--foxglove {text!r}: give [HOST:]PORT with a port in 0..65535")
    return host, port


class FoxgloveSink:
    """Serves published records over foxglove-sdk's WebSocket server (``url``)."""

    def __init__(
        self, host: str = DEFAULT_ADDRESS[0], port: int = DEFAULT_ADDRESS[1], name: str = ""
    ) -> None:
        try:
            import foxglove
        except ImportError as exc:
            raise InputError(f"--foxglove needs foxglove-sdk: {FOXGLOVE_EXTRA_HINT}") from exc
        self._fg = foxglove
        self._ctx = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=name or "continuum-wrench", host=host, port=port, context=self._ctx
            )
        except Exception as exc:  # the SDK raises its own error for a port in use
            raise InputError(f"--foxglove {host}:{port}: cannot serve there ({exc})") from exc
        self.host, self.port = host, int(self._server.port)
        shown = f"[{host}]" if ":" in host else host  # an IPv6 address goes in brackets
        self.url = f"ws://{shown}:{self.port}"
        self.mode = "foxglove"
        self._channels: dict[str, tuple[Any, Callable[[int, Any], bytes]]] = {}
        self._static: tuple[int, Any] | None = None
        self._static_at = 0.0
        self.published = 0

    def _channel(self, topic: str) -> tuple[Any, Callable[[int, Any], bytes]]:
        hit = self._channels.get(topic)
        if hit is None:
            cls = RECORD_TYPES[topic]
            enc = record_encoder(cls)
            schema = self._fg.Schema(
                name=cls.schema_name, encoding="ros2msg", data=cls.msgdef.encode()
            )
            channel = self._fg.Channel(
                topic,
                schema=schema,
                message_encoding="cdr",
                context=self._ctx,
                metadata=channel_metadata(cls),
            )
            hit = self._channels[topic] = (channel, enc)
        return hit

    def publish(self, topic: str, stamp_ns: int, record: Any) -> None:
        """Send one record to every viewer (only recorded topics: the view is the file's)."""
        if topic not in TOPICS:
            return
        channel, enc = self._channel(topic)
        cls = RECORD_TYPES[topic]
        channel.log(enc(stamp_ns, cls.coerce(record)), log_time=stamp_ns)
        self.published += 1
        now = time.monotonic()
        if topic == TfStatic.topic:
            self._static, self._static_at = (stamp_ns, record), now
        elif self._static is not None and now - self._static_at >= STATIC_REPEAT_S:
            self._static_at = now
            static, senc = self._channel(TfStatic.topic)
            static.log(senc(stamp_ns, TfStatic.coerce(self._static[1])), log_time=stamp_ns)

    def close(self) -> None:
        for channel, _ in self._channels.values():
            channel.close()
        self._server.stop()

    def stats(self) -> dict[str, Any]:
        return {"published": self.published, "url": self.url}


def foxglove_view_in_child(
    host: str = DEFAULT_ADDRESS[0],
    port: int = DEFAULT_ADDRESS[1],
    *,
    rate_hz: float = DEFAULT_RATE_HZ,
    on_thread_start: Callable[[], None] | None = None,
) -> Any:
    """A :class:`FoxgloveSink` in a child process (``ChildProcessSink``): every recorded
    topic, the per-sample ones thinned to ``rate_hz``; its ``url`` is the server's."""
    from continuum_wrench.logging.process_sink import ChildProcessSink

    if not 0 < rate_hz <= 1e4:
        raise InputError(f"the Foxglove view's rate must be in (0, 1e4] Hz, got {rate_hz}")
    try:
        import foxglove  # noqa: F401  (fail here, with the fix, not in the child)
    except ImportError as exc:
        raise InputError(f"--foxglove needs foxglove-sdk: {FOXGLOVE_EXTRA_HINT}") from exc
    # every topic at most rate_hz, but the ones where each message counts (events, the
    # static frames, tares); /tf and the markers come slower than that anyway
    whole = {Event.topic, TfStatic.topic, LoadCellTare.topic}
    per_sample = [t for t in TOPICS if t not in whole]
    return ChildProcessSink(
        f"{__name__}:FoxgloveSink",
        {"host": host, "port": port},
        topics=list(TOPICS),
        min_period_s=dict.fromkeys(per_sample, 1.0 / rate_hz),
        on_thread_start=on_thread_start,
    )
