"""Property tests: no decoder raises, whatever the bytes; a dropped message always has a reason."""

import msgpack
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from agent import messages as m
from agent.runtime import _peek_tick

KINDS = list(m.KINDS)

# msgpack-shaped garbage: maps with the real keys and wrong types, nested junk, NaN, huge ints.
values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**63), max_value=2**64 - 1)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.binary(max_size=64)
    | st.text(max_size=16),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=4)
    ),
    max_leaves=12,
)
maps = st.fixed_dictionaries(
    {},
    optional={
        key: values | st.just(good)
        for key, good in {
            "v": m.SCHEMA,
            "k": "tx",
            "s": 3,
            "t": 7,
            "ts": 1.5,
            "q": 2,
            "g": 1,
        }.items()
    }
    | {"p": values, "vel": values, "a": values, "peers": values, "state": values, "c": values},
)


def check(payload: bytes) -> None:
    _peek_tick(payload)
    for kind in KINDS:
        msg, why = m.decode(payload, kind, dim=2)
        assert (msg is None) == (why is not None)
    batch, drops = m.decode_tx_batch([payload, payload], 7, 2, 3, 14, 5)
    assert len(batch) + len(drops) == 2
    header, batch, drops = m.decode_rx_batch(payload, 7, 2, 3, 14, 5)
    assert (header is None) == (batch is None) and (header is not None or len(drops) == 1)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2048))
def test_random_bytes_never_raise(payload):
    check(payload)


@settings(max_examples=300, deadline=None)
@given(maps)
def test_msgpack_maps_with_wrong_types_never_raise(body):
    check(msgpack.packb(body, use_bin_type=True))


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_truncated_and_bit_flipped_messages_never_raise(data):
    rng = np.random.default_rng(0)
    h = m.Header(3, 7, 1.5, 2)
    good = [
        m.encode(
            m.Tx(
                h,
                1,
                rng.normal(size=2),
                rng.normal(size=2),
                rng.normal(size=(3, 14)),
                rng.normal(size=(3, 5, 3)),
            )
        ),
        m.encode(m.Cmd(h, rng.normal(size=2))),
        m.encode(m.Mocap(h, rng.normal(size=2), None)),
        m.encode(m.Mocap(h, rng.normal(size=2), rng.normal(size=2))),
        m.encode(m.Rx(m.Header(m.RADIO, 7, 1.5, 2), (b"short", bytes(200)))),
        m.encode(m.Truth(h, rng.normal(size=(4, 2)), rng.normal(size=(4, 2)))),
    ]
    payload = bytearray(data.draw(st.sampled_from(good)))
    cut = data.draw(st.integers(0, len(payload)))
    flips = data.draw(st.lists(st.integers(0, max(0, cut - 1)), max_size=4))
    payload = payload[:cut]
    for i in flips:
        if payload:
            payload[i] ^= 0xFF
    check(bytes(payload))
