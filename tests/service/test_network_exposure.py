"""Nothing of a simulated run is reachable from the network (issue: the sim bus was on eth0).

A real ``run`` and a real ``teleop`` are started as a user starts them; while they run, every
internet socket of the whole process tree (the service, the fork server, the simulated
board, the live view) is looked up in the kernel's tables. Each one must be bound to a
loopback address (or to none, an unbound sender), and no multicast group may have been
joined on any interface but ``lo``.
"""

from __future__ import annotations

import ipaddress
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.skipif(not Path("/proc/net/udp").exists(), reason="needs Linux /proc/net")

TABLES = ("tcp", "tcp6", "udp", "udp6", "raw", "raw6")


def _tree(root: int) -> set[int]:
    """``root`` and all its descendants (from /proc/*/stat)."""
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        parent[int(d)] = int(stat.rsplit(")", 1)[1].split()[1])
    tree, grew = {root}, True
    while grew:
        grew = False
        for pid, ppid in parent.items():
            if ppid in tree and pid not in tree:
                tree.add(pid)
                grew = True
    return tree


def _socket_inodes(pids: set[int]) -> set[int]:
    out: set[int] = set()
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                out.add(int(link[8:-1]))
    return out


def _address(hex_addr: str) -> tuple[str, int]:
    host, port = hex_addr.split(":")
    raw = bytes.fromhex(host)
    if len(raw) == 4:
        ip = socket.inet_ntop(socket.AF_INET, raw[::-1])
    else:  # four host-order 32-bit words
        words = [raw[i : i + 4][::-1] for i in range(0, 16, 4)]
        ip = socket.inet_ntop(socket.AF_INET6, b"".join(words))
    return ip, int(port, 16)


def _inet_sockets(inodes: set[int]) -> list[tuple[str, str, int]]:
    """(table, local ip, local port) of every internet socket among ``inodes``."""
    out = []
    for table in TABLES:
        try:
            lines = Path(f"/proc/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if int(f[9]) in inodes:
                out.append((table, *_address(f[1])))
    return out


def _groups() -> set[tuple[str, str]]:
    """(interface, group) of every IPv4 and IPv6 multicast membership of this host."""
    out: set[tuple[str, str]] = set()
    dev = ""
    for line in Path("/proc/net/igmp").read_text().splitlines()[1:]:
        if not line.startswith(("\t", " ")):
            dev = line.split()[1]
        elif line.strip():
            out.add((dev, line.split()[0]))
    with_v6 = Path("/proc/net/igmp6")
    if with_v6.exists():
        for line in with_v6.read_text().splitlines():
            f = line.split()
            if len(f) >= 3:
                out.add((f[1], f[2]))
    return out


def _exposed(sockets: list[tuple[str, str, int]]) -> list[tuple[str, str, int]]:
    bad = []
    for table, ip, port in sockets:
        addr = ipaddress.ip_address(ip)
        unbound = addr.is_unspecified and port == 0  # a sender nobody can reach
        if not (addr.is_loopback or unbound):
            bad.append((table, ip, port))
    return bad


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _watch(cmd: list[str], ready, tmp_path: Path) -> tuple[list, set, int, str]:
    """Run ``cmd``; once ``ready(sockets)`` holds, take snapshots until it exits."""
    before = _groups()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        cmd, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env
    )
    seen: list[tuple[str, str, int]] = []
    joined: set[tuple[str, str]] = set()
    up = False
    try:
        for _ in range(3000):  # bounded: at most a few minutes of 50 ms polls
            if proc.poll() is not None:
                break
            sockets = _inet_sockets(_socket_inodes(_tree(proc.pid)))
            up = up or ready(sockets, len(_tree(proc.pid)))
            if up:
                seen += sockets
                joined |= _groups() - before
            time.sleep(0.05)  # a sampling period, not a synchronisation
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert up, f"the run never came up: {err.decode(errors='replace')[-2000:]}"
    return seen, joined, proc.returncode, err.decode(errors="replace")


def _board_and_port(want: tuple[str, int]):
    def ready(sockets, n_processes):
        # the service, the fork server and the board at least; the listener is bound
        return n_processes >= 3 and any((ip, port) == want for _, ip, port in sockets)

    return ready


@pytest.mark.slow
def test_a_run_with_a_live_view_listens_on_loopback_only(tmp_path):
    cmd = [
        sys.executable, "-m", "continuum_wrench", "run", "--backend", "sim://",
        "--duration", "6", "--view", "--cpu", "none",
    ]  # fmt: skip
    seen, joined, rc, err = _watch(cmd, _board_and_port(("127.0.0.1", 9876)), tmp_path)
    assert rc == 0, err
    assert seen, "no internet socket seen at all: the check looked at nothing"
    assert _exposed(seen) == []
    assert not {(dev, g) for dev, g in joined if dev != "lo"}, joined


@pytest.mark.slow
def test_a_teleop_run_listens_on_loopback_only(tmp_path):
    key = tmp_path / "teleop.key"
    key.write_text(os.urandom(32).hex() + "\n")
    key.chmod(0o600)
    port = _free_port(socket.SOCK_DGRAM)
    cmd = [
        sys.executable, "-m", "continuum_wrench", "teleop", "--backend", "sim://",
        "--key", str(key), "--listen", f"127.0.0.1:{port}", "--duration", "4",
        "--cpu", "none",
    ]  # fmt: skip
    seen, joined, rc, err = _watch(cmd, _board_and_port(("127.0.0.1", port)), tmp_path)
    assert rc == 0, err
    assert ("udp", "127.0.0.1", port) in seen
    assert _exposed(seen) == []
    assert not {(dev, g) for dev, g in joined if dev != "lo"}, joined


def test_the_check_sees_an_exposed_socket():
    """The checker itself: a socket on 0.0.0.0 of this process is found and flagged."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 0))
        port = s.getsockname()[1]
        found = _inet_sockets(_socket_inodes({os.getpid()}))
        assert ("udp", "0.0.0.0", port) in found
        assert ("udp", "0.0.0.0", port) in _exposed(found)
