"""Property tests: no decoder raises, whatever the bytes; a dropped message always has a reason."""

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agent import messages as m
from agent import records as records_mod
from agent.inbox import peek_tick as _peek_tick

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


def _piece_by_piece(payload, *args, **kwargs):
    """decode_rx_batch without its whole-bundle path: the checks that say what is wrong."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(records_mod, "_rx_batch_whole", lambda *a: None)
        return m.decode_rx_batch(payload, *args, **kwargs)


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return a.shape == b.shape and np.array_equal(a, b)
    if isinstance(a, m.TxBatch):
        return all(_same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__)
    return a == b


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_the_whole_bundle_path_gives_what_the_checks_piece_by_piece_give(data):
    """Every bundle an agent takes is read by one compiled call (agent.kernel.rx_bundle_ok)
    when it passes every check; whatever it is, good or with bytes flipped anywhere (header,
    lengths, records), the result is the one the piece-by-piece checks give. (The whole path
    may turn down what those take, a reserved byte set say: it then hands the bundle to them.)"""
    count = data.draw(st.integers(1, 9))
    relay = data.draw(st.booleans())
    groups, shape = (5, (2, 3, 14, 5)) if relay else (None, (2, 3, 14, 0))
    rng = np.random.default_rng(count)
    records = [
        m.encode(
            m.Tx(
                m.Header(s, data.draw(st.integers(4, 8)), 1.5, 10 + s),
                s % 5,
                rng.normal(size=2),
                rng.normal(size=2),
                rng.normal(size=(3, 14)),
                rng.normal(size=(3, 5, 3)) if relay else None,
            )
        )
        for s in range(count)
    ]
    payload = bytearray(m.encode(m.Rx(m.Header(m.RADIO, 7, 2.5, 3), tuple(records))))
    flips = data.draw(st.lists(st.integers(0, len(payload) - 1), max_size=3))
    for i in flips:
        payload[i] ^= data.draw(st.integers(1, 255))
    payload = bytes(payload)
    oldest = data.draw(st.sampled_from([None, 5]))
    got = m.decode_rx_batch(payload, 7, 2, 3, 14, groups, oldest_tick=oldest)
    ref = _piece_by_piece(payload, 7, 2, 3, 14, groups, oldest_tick=oldest)
    assert all(_same(a, b) for a, b in zip(got, ref, strict=True))
    whole = records_mod._rx_batch_whole(payload, 7, shape, 7 if oldest is None else oldest)
    if not flips:  # a bundle with every record good is read whole (the radio's, every tick)
        assert (whole is not None) == (len(ref[1]) == count and not ref[2])
