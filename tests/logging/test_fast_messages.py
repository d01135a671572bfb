"""The recorder's fast Message path writes exactly the bytes mcap's own writer writes."""

from __future__ import annotations

import io

from hypothesis import given
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from continuum_wrench.logging.fast_messages import FastMessages

messages = st.lists(
    st.tuples(
        st.integers(0, 1),  # which channel
        st.integers(0, 2**63 - 1),  # log time (any order)
        st.binary(max_size=300),
        st.integers(0, 2**32 - 1),
    ),
    max_size=80,
)


def _write(msgs, fast: bool, chunk_size: int) -> bytes:
    out = io.BytesIO()
    w = Writer(out, chunk_size=chunk_size, compression=CompressionType.NONE)
    w.start(profile="ros2", library="test")
    sid = w.register_schema("s", "ros2msg", b"int32 a")
    cids = [w.register_channel(f"/t{i}", "cdr", sid) for i in range(2)]
    helper = FastMessages.attach(w)
    assert helper is not None  # the installed mcap is the one this path knows
    for ch, t, data, seq in msgs:
        if fast:
            helper.add(cids[ch], t, data, seq)
        else:
            w.add_message(cids[ch], t, data, t, seq)
    w.finish()
    return out.getvalue()


@given(messages, st.sampled_from([64, 1024, 1 << 20]))
def test_fast_path_bytes_equal_the_writers(msgs, chunk_size):
    fast = _write(msgs, True, chunk_size)
    assert fast == _write(msgs, False, chunk_size)
    got = [
        (m.channel_id, m.log_time, m.data, m.sequence)
        for _s, _c, m in make_reader(io.BytesIO(fast)).iter_messages(log_time_order=False)
    ]
    assert len(got) == len(msgs)
