"""``run --foxglove``: a Foxglove WebSocket client connects, sees the advertised topics with
their ROS 2 schemas, subscribes to /wrench/estimate and receives its CDR messages."""

from __future__ import annotations

import json
import os
import re
import signal
import struct
import subprocess
import sys
import time

import pytest
from websockets.sync.client import connect

from continuum_wrench.cli import main
from continuum_wrench.errors import InputError
from continuum_wrench.logging.foxglove_sink import parse_address

GUARD_S = 60.0  # only against a hang


def _url(proc: subprocess.Popen[str]) -> str:
    deadline = time.monotonic() + GUARD_S
    assert proc.stderr is not None
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        m = re.search(r"Foxglove view: open a connection to (ws://\S+)", line)
        if m:
            return m.group(1)
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"no Foxglove URL (exit {proc.poll()})")


def test_a_websocket_client_receives_the_advertised_wrench_estimate() -> None:
    argv = [sys.executable, "-m", "continuum_wrench", "run", "--duration", "60"]
    proc = subprocess.Popen(
        [*argv, "--backend", "sim://?clock=paced", "--foxglove", "127.0.0.1:0"],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        url = _url(proc)
        assert url.startswith("ws://127.0.0.1:")  # loopback unless a host is given
        with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=GUARD_S) as ws:
            channels: dict[str, dict] = {}
            wanted = {"/wrench/estimate", "/tf", "/robot/markers"}
            while not wanted <= set(channels):
                msg = json.loads(ws.recv(timeout=GUARD_S))
                if msg["op"] == "advertise":
                    channels |= {c["topic"]: c for c in msg["channels"]}
            est = channels["/wrench/estimate"]
            assert (est["encoding"], est["schemaEncoding"]) == ("cdr", "ros2msg")
            assert est["schemaName"] == "geometry_msgs/msg/WrenchStamped"
            assert channels["/tf"]["schemaName"] == "tf2_msgs/msg/TFMessage"
            assert channels["/robot/markers"]["schemaName"] == "visualization_msgs/msg/MarkerArray"
            sub = {"id": 7, "channelId": est["id"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [sub]}))
            stamps = []
            while len(stamps) < 20:
                data = ws.recv(timeout=GUARD_S)
                if isinstance(data, bytes) and data[0] == 0x01:  # MessageData
                    sid, log_time = struct.unpack_from("<IQ", data, 1)
                    payload = data[13:]
                    assert sid == 7 and payload[:4] == b"\x00\x01\x00\x00"  # CDR, LE
                    assert b"wrench_point" in payload
                    stamps.append(log_time)
        assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
        assert abs(stamps[-1] - time.time_ns()) < 120 * 10**9  # the system clock
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(GUARD_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert code == 0


def test_the_address_is_checked_by_name(capsys) -> None:
    assert parse_address("9000") == ("127.0.0.1", 9000)
    assert parse_address("0.0.0.0:9001") == ("0.0.0.0", 9001)
    assert parse_address("[::1]:9002") == ("::1", 9002)
    for bad in ("x", "host:99999", "[::1]9"):
        with pytest.raises(InputError, match="--foxglove"):
            parse_address(bad)
    with pytest.raises(SystemExit) as exc:
        main(["run", "--foxglove", "host:notaport"])
    assert exc.value.code == 2
    assert "--foxglove" in capsys.readouterr().err
