"""The Rerun live view: a real .rrd read back with rerun's own reader; loopback serving."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from continuum_wrench.errors import BadRecordError, InputError
from continuum_wrench.logging import QueuedSink
from tests.waiting import wait_until

from .records import cycle

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from continuum_wrench.logging.rerun_sink import N_TO_G, RerunSink  # noqa: E402

T0 = 7_000_000_000


def _shape(i: int) -> dict:
    z = np.linspace(0.0, 0.1, 25)
    line = np.c_[0.01 * np.sin(i * 1e-3) * z, np.zeros_like(z), z]
    tip = np.eye(4)
    tip[:3, 3] = line[-1]
    return {
        "points": [line, line + np.array([0.004, 0, 0]), line - np.array([0.004, 0, 0])],
        "disk_frames": [np.eye(4), tip],
    }


def _entities(path):
    reader = RrdReader(str(path))
    out: dict[str, list] = {}
    for ch in reader.stream():
        out.setdefault(ch.entity_path, []).append(ch.to_record_batch())
    return reader, out


def _column(batches, name):
    vals = []
    for b in batches:
        if name in b.schema.names:
            vals.extend(b.column(name).to_pylist())
    return vals


def test_saved_view_holds_decimated_force_series_and_the_3d_entities(tmp_path):
    path = tmp_path / "view.rrd"
    sink = QueuedSink(RerunSink("save", path, rate_hz=20, shape_rate_hz=5, batch_s=0.2), 50_000)
    forces = []
    n = 2000  # 2 s at 1 kHz
    for i in range(n):
        stamp = T0 + i * 1_000_000
        recs = cycle(i, stamp)
        for topic, record in recs.items():
            sink.publish(topic, stamp, record)
        forces.append(recs["/wrench/estimate"]["force_n"])
        sink.publish("/robot/shape", stamp, _shape(i))
        if i == 500:
            sink.publish("/events", stamp, {"level": "warn", "code": "gap", "text": "2 samples"})
        sink.publish("/timing", stamp, {"not": "shown"})  # ignored topic, any record
    sink.close(20)
    s = sink.stats()
    assert s["errors"] == 0 and s["dropped"] == 0, s

    reader, ents = _entities(path)
    assert reader.blueprints(), "the default blueprint is stored with the recording"
    for e in (
        "/force/components",
        "/force/bound",
        "/moment/components",
        "/backbone/effort",
        "/quality/chi",
        "/force/truth",
        "/robot/backbones",
        "/robot/end_disk",
        "/robot/wrench",
        "/events",
    ):
        assert e in ents, (e, sorted(ents))
    f_rows = [r for r in _column(ents["/force/components"], "Scalars:scalars") if r is not None]
    t_rows = [t for t in _column(ents["/force/components"], "time") if t is not None]
    # decimated to 20 Hz: about 40 rows for 2 s, not 2000
    assert 35 <= len(f_rows) <= 41
    assert all(len(r) == 3 for r in f_rows)
    # the first row is the first sample, in grams
    assert np.allclose(f_rows[0], np.array(forces[0]) * N_TO_G)
    assert len(t_rows) == len(f_rows)
    effort = [r for r in _column(ents["/backbone/effort"], "Scalars:scalars") if r is not None]
    assert all(len(r) == 9 for r in effort) and effort
    strips = [r for r in _column(ents["/robot/backbones"], "LineStrips3D:strips") if r is not None]
    assert 8 <= len(strips) <= 11 and len(strips[0]) == 3  # 5 Hz, three backbones
    arrows = [r for r in _column(ents["/robot/wrench"], "Arrows3D:origins") if r is not None]
    kept = [_shape(i)["disk_frames"][-1][:3, 3] for i in range(0, n, 200)]  # 5 Hz of 1 kHz
    assert len(arrows) == len(kept)
    for got in arrows:  # every arrow starts at the end disk of a displayed shape (float32)
        assert min(np.abs(np.asarray(got[0]) - k).max() for k in kept) < 1e-6


def test_bad_shape_is_a_typed_error_and_options_are_checked(tmp_path):
    sink = RerunSink("save", tmp_path / "v.rrd")
    with pytest.raises(BadRecordError, match="robot/shape"):
        sink.publish("/robot/shape", T0, {"points": [[0.0, 0.0]]})
    with pytest.raises(BadRecordError, match="wrench"):
        sink.publish("/wrench/estimate", T0, {"force_n": [1.0]})
    sink.close()
    with pytest.raises(InputError, match="mode"):
        RerunSink("spawn")
    with pytest.raises(InputError, match="path"):
        RerunSink("save")
    with pytest.raises(InputError, match="rate_hz"):
        RerunSink("save", tmp_path / "x.rrd", rate_hz=0)


def _listening(port: int) -> list[str]:
    """Local addresses listening on ``port`` (from /proc/net/tcp and tcp6)."""
    found = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.rsplit(":", 1)
            if int(p, 16) == port and state == "0A":
                found.append(addr)
    return found


def test_serve_binds_loopback_only(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sink = RerunSink("serve", port=port)
    try:
        sink.publish("/wrench/estimate", T0, {"force_n": [0, 0, 0.1], "torque_nm": [0, 0, 0]})
        addrs = _listening(port)
        assert addrs, "the gRPC server is not listening"
        assert all(a == "0100007F" for a in addrs), addrs  # 127.0.0.1 only, not 0.0.0.0
        with socket.create_connection(("127.0.0.1", port), timeout=5):
            pass
        assert sink.url == f"rerun+http://127.0.0.1:{port}/proxy"
    finally:
        sink.close()


def test_missing_rerun_fails_fast_naming_the_extra():
    code = (
        "import sys; sys.modules['rerun'] = None\n"
        "from continuum_wrench.logging import RerunSink\n"
        "from continuum_wrench.errors import DependencyMissingError\n"
        "try:\n    RerunSink('save', 'x.rrd')\n"
        "except DependencyMissingError as e:\n    print(e)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert "pip install 'continuum-wrench[view]'" in out.stdout, out.stderr


def test_connect_streams_to_a_headless_receiver(tmp_path):
    import shutil
    import signal

    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not Path(exe).exists():
        pytest.skip("no rerun executable")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "received.rrd"
    recv = subprocess.Popen(
        [exe, "--bind", "127.0.0.1", "--port", str(port), "--save", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_until(lambda: _listens(port), f"the receiver to listen on port {port}", poll_s=0.05)
        sink = RerunSink("connect", url=f"rerun+http://127.0.0.1:{port}/proxy", rate_hz=50)
        for i in range(1000):
            stamp = T0 + i * 1_000_000
            sink.publish(
                "/wrench/estimate", stamp, {"force_n": [0, 0, 1e-3 * i], "torque_nm": [0, 0, 0]}
            )
        sink.close()
        wait_until(  # the receiver writes what it got
            lambda: out.exists() and _rows(out, "/force/components") >= 50,
            "the receiver to write 50 rows of /force/components",
            poll_s=0.05,
        )
    finally:
        recv.send_signal(signal.SIGINT)
        try:
            recv.wait(10)
        except subprocess.TimeoutExpired:
            recv.kill()
            recv.wait(5)
    assert _rows(out, "/force/components") == 50  # 1 s of 1 kHz decimated to 50 Hz


def _listens(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
    except OSError:
        return False
    return True


def _rows(path, entity):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a receiver's file may lack the footer
        try:
            return sum(
                c.num_rows
                for c in RrdReader(str(path)).stream()
                if c.entity_path == entity and not c.is_static
            )
        except Exception:
            return 0
