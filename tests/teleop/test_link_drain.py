"""The UDP endpoint in the event loop: whatever arrives, one counter per datagram and nothing
escapes the reader (the reported crash: a signed command of 1e308 raised OverflowError in
the drain, a traceback per datagram, in no counter and no event)."""

from __future__ import annotations

import asyncio
import socket
import struct

from continuum_wrench.teleop.config import TeleopConfig
from continuum_wrench.teleop.link import MasterLink
from continuum_wrench.teleop.protocol import encode_command

KEY = bytes(range(32))
CFG = TeleopConfig()


def _nan(mantissa: int) -> float:
    return struct.unpack("<d", struct.pack("<Q", (0x7FF << 52) | mantissa))[0]


def _datagrams(now_ns: int) -> list[tuple[bytes, str]]:
    """(datagram, the category it must end in), one session, increasing sequences."""

    def c(seq, values, mode=0, buttons=1, key=KEY):
        return encode_command(key, 42, seq, now_ns, mode, buttons, values)

    return [
        (c(1, [0, 0, 0, 1, 0, 0, 0]), "accepted"),
        (c(2, [1e308, 0, 0, 1, 0, 0, 0]), "invalid"),
        (c(3, [1e308, 1e308, 1e308, 1e308, 1e308, 1e308, 1e308]), "invalid"),
        (c(4, [-1.7976931348623157e308, 0, 0, 0, 0, 0, 0], mode=1), "invalid"),
        (c(5, [0, 0, 0, 1e308, 0, 0, 0], mode=1), "invalid"),
        (c(6, [_nan(1), 0, 0, 1, 0, 0, 0]), "invalid"),
        (c(7, [5e-324, -0.0, 0, 1, 0, 0, 0]), "accepted"),
        (c(8, [0, 0, 0, 1, 0, 0, 0], mode=200), "invalid"),
        (c(9, [0, 0, 0, 1, 0, 0, 0], key=bytes(32)), "forged"),
        (c(7, [0, 0, 0, 1, 0, 0, 0]), "replayed"),
        (b"", "malformed"),
        (b"\xff" * 2048, "malformed"),
        (c(10, [0, 0, 0, 1, 0, 0, 0])[:-1], "malformed"),
    ]


def _pair() -> tuple[socket.socket, socket.socket]:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setblocking(False)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    return rx, tx


def test_the_drain_counts_every_datagram_once_and_raises_nothing():
    import time

    from continuum_wrench.teleop.link import LinkReceiver

    rx_sock, tx = _pair()
    link = MasterLink(LinkReceiver(KEY, CFG.link, CFG.safety), rx_sock)
    try:
        expected = dict.fromkeys(link.receiver.counts, 0)
        for d, cat in _datagrams(time.time_ns()):  # the drain stamps with the real clocks
            tx.sendto(d, rx_sock.getsockname())
            expected[cat] += 1
        # loopback UDP is in the receive buffer when sendto returns: one drain reads them all
        link._drain()
        assert link.receiver.counts == expected
        assert link.receiver.latest.cmd.seq == 7 and link.socket_errors == [0]
        codes = [code for _l, code, _t in link.receiver.poll(time.monotonic_ns())]
        assert "TELEOP_REFUSED_INVALID" in codes and codes.count("LINK_DROP") == 3
    finally:
        link.close()
        tx.close()


def test_in_the_event_loop_nothing_reaches_the_exception_handler():
    async def main() -> tuple[dict[str, int], list[dict]]:
        import time

        loop = asyncio.get_running_loop()
        errors: list[dict] = []
        loop.set_exception_handler(lambda _loop, ctx: errors.append(ctx))
        link = await MasterLink.open(KEY, CFG.link, CFG.safety, listen="127.0.0.1:0")
        done = asyncio.Event()
        items = _datagrams(time.time_ns())
        receive = link.receiver.receive

        def counting(*a):  # wake the test when the last datagram has been decided
            verdict = receive(*a)
            if sum(link.receiver.counts.values()) == len(items):
                done.set()
            return verdict

        link.receiver.receive = counting  # type: ignore[method-assign]
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for d, _cat in items:
                tx.sendto(d, link.address)
            await asyncio.wait_for(done.wait(), timeout=30)  # a bound, not a synchronisation
        finally:
            tx.close()
            link.close()
        return dict(link.receiver.counts), errors

    counts, errors = asyncio.run(main())
    assert errors == []
    expected = {k: 0 for k in counts}
    for _d, cat in _datagrams(0):
        expected[cat] += 1
    assert counts == expected
