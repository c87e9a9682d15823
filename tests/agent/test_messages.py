"""Wire messages: every type round-trips; bad payloads are dropped with a reason, never raised."""

import struct

import msgpack
import numpy as np
import pytest

from agent import messages as m
from agent import records, wire

H = m.Header(sender=3, tick=41, stamp_s=12.5, seq=7)
RNG = np.random.default_rng(0)
SAMPLES = {
    "mocap": m.Mocap(H, RNG.normal(size=2), RNG.normal(size=2)),
    "tx": m.Tx(
        H,
        2,
        RNG.normal(size=2),
        RNG.normal(size=2),
        RNG.normal(size=(3, 14)),
        RNG.normal(size=(3, 5, 3)),
    ),
    "rx": m.Rx(H, (b"one", b"two")),
    "cmd": m.Cmd(H, np.array([0.5, -1.0])),
    "status": m.Status(H, "braking", {"dropped": 4, "watchdog": 1}),
    "truth": m.Truth(H, RNG.normal(size=(6, 2)), RNG.normal(size=(6, 2))),
}


def same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.shape == b.shape and np.array_equal(a, b)
    if hasattr(a, "__dataclass_fields__"):
        return type(a) is type(b) and all(
            same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__
        )
    return a == b


@pytest.mark.parametrize("kind", sorted(SAMPLES))
def test_every_message_type_round_trips(kind):
    msg = SAMPLES[kind]
    back, why = m.decode(m.encode(msg), kind, sender=3)
    assert why is None and same(back, msg)


def test_mocap_without_velocity_and_tx_without_group_blocks_round_trip():
    for msg, kind in (
        (m.Mocap(H, np.zeros(3), None), "mocap"),
        (m.Tx(H, 0, np.zeros(2), np.zeros(2), np.zeros((3, 14))), "tx"),
    ):
        back, why = m.decode(m.encode(msg), kind)
        assert why is None and same(back, msg)


def test_the_command_paths_encoder_writes_the_record_of_a_cmd_message():
    for accel in (np.array([0.25, -1.5]), np.array([0.0, 1.0, -2.0])):
        # The record's layout (messages.py): magic, schema, 0, sender, D, tick, stamp, seq,
        # then D little-endian float64.
        head = (b"ZSCM", m.SCHEMA, 0, H.sender, len(accel), H.tick, H.stamp_s, H.seq)
        want = struct.pack("<4sHHiIqdq", *head) + accel.astype("<f8").tobytes()
        got = m.encode_cmd(H.sender, H.tick, H.stamp_s, H.seq, accel)
        assert got == want == m.encode(m.Cmd(H, accel))
        back, why = m.decode(got, "cmd", sender=H.sender, dim=len(accel))
        assert why is None and same(back, m.Cmd(H, accel))


def body(**over):
    b = msgpack.unpackb(m.encode(SAMPLES["truth"]), raw=False)
    b.update(over)
    return msgpack.packb(b, use_bin_type=True)


@pytest.mark.parametrize(
    ("payload", "kind", "reason"),
    [
        (b"\xc1garbage", "truth", "not msgpack"),
        (m.encode(SAMPLES["truth"])[:-3], "truth", "not msgpack"),
        (msgpack.packb([1, 2]), "truth", "not a map"),
        (body(v=m.SCHEMA + 1), "truth", "schema"),
        (body(k="tx"), "truth", "kind"),
        (body(s=9), "truth", "does not match its key"),
        (body(p=[[1, 2], np.array([np.nan, 0.0]).tobytes()]), "truth", "not finite"),
        (body(p=[[6, 3], np.zeros(18).tobytes()]), "truth", "shapes"),
        (body(p=[[6, 2], b"short"]), "truth", "bytes"),
        (body(p=[[10**9, 2], b""]), "truth", "shape"),
        (body(q=-1), "truth", "seq"),
        (body(ts=float("inf")), "truth", "stamp"),
        (body(t="7"), "truth", "tick"),
        (b"x" * (m.MAX_MESSAGE_BYTES + 1), "truth", "too large"),
    ],
)
def test_bad_payloads_are_dropped_with_a_reason(payload, kind, reason):
    msg, why = m.decode(payload, kind, sender=3, dim=2)
    assert msg is None and reason in why


def test_decode_never_raises_on_random_bytes():
    rng = np.random.default_rng(1)
    for size in (0, 1, 5, 40, 400):
        for _ in range(50):
            for kind in m.KINDS:
                msg, why = m.decode(rng.bytes(size), kind)
                assert msg is None and why


def _tx(sender, tick=7, group=1, blocks=None, seq=1):
    rng = np.random.default_rng(sender)
    return m.encode(
        m.Tx(
            m.Header(sender, tick, 1.5, seq),
            group,
            rng.normal(size=2),
            rng.normal(size=2),
            rng.normal(size=(3, 14)) if blocks is None else blocks,
            rng.normal(size=(3, 5, 3)),
        )
    )


def test_a_bundle_decodes_to_the_same_arrays_as_message_by_message():
    payloads = [_tx(s, group=s % 5, seq=10 + s) for s in range(6)]
    batch, drops = m.decode_tx_batch(payloads, 7, 2, 3, 14, 5)
    assert drops == [] and len(batch) == 6
    for i, raw in enumerate(payloads):
        one, _ = m.decode(raw, "tx", dim=2)
        assert batch.ids[i] == one.header.sender and batch.groups[i] == one.group
        assert batch.seqs[i] == one.header.seq
        np.testing.assert_array_equal(batch.pos[i], one.pos)
        np.testing.assert_array_equal(batch.vel[i], one.vel)
        np.testing.assert_array_equal(batch.blocks[i], one.blocks)
        np.testing.assert_array_equal(batch.group_blocks[i], one.group_blocks)


def test_a_bundle_drops_each_bad_peer_and_keeps_the_rest():
    nan_blocks = np.full((3, 14), np.nan)
    payloads = [
        _tx(0),
        b"\x93garbage",
        _tx(1, tick=6),  # another tick
        _tx(2, blocks=np.zeros((2, 14))),  # wrong block shape
        _tx(3, blocks=nan_blocks),
        _tx(0),  # the same sender twice
        msgpack.packb({"v": 1, "k": "tx"}),
        _tx(4),
    ]
    batch, drops = m.decode_tx_batch(payloads, 7, 2, 3, 14, 5)
    assert list(batch.ids) == [0, 4]
    assert len(drops) == 6
    assert any("tick 6" in d for d in drops) and any("not finite" in d for d in drops)
    assert any("twice" in d for d in drops) and any("bytes for a record" in d for d in drops)


def test_an_empty_bundle_is_an_empty_batch():
    batch, drops = m.decode_tx_batch([], 0, 3, 3, 21, None)
    assert len(batch) == 0 and drops == [] and batch.blocks.shape == (0, 3, 21)
    assert batch.group_blocks is None


def test_bad_tx_records_are_dropped_with_a_reason():
    good = _tx(3)
    huge = bytearray(good)
    huge[44:46] = (60000).to_bytes(2, "little")  # the header claims F = 60000
    nan = bytearray(good)
    nan[-8:] = np.array([np.nan]).tobytes()
    cases = [
        (good[:40], "not a tx record"),
        (good[:-8], "bytes for a record"),
        (b"XXXX" + good[4:], "not a tx record"),
        (bytes(huge), "absurd shape"),
        (bytes(nan), "not finite"),
    ]
    for payload, reason in cases:
        got, why = m.decode(payload, "tx", dim=2)
        assert got is None and reason in why, (reason, why)
    got, why = m.decode(good, "tx", sender=4)
    assert got is None and "does not match its key" in why
    assert m.decode(good, "tx", sender=3)[0].header.sender == 3


def test_a_bundle_of_90_records_decodes_without_a_per_peer_message_object():
    payloads = [_tx(s, group=s % 5) for s in range(90)]
    batch, drops = m.decode_tx_batch(payloads, 7, 2, 3, 14, 5, key_senders=list(range(90)))
    assert drops == [] and len(batch) == 90 and batch.group_blocks.shape == (90, 3, 5, 3)
    batch, drops = m.decode_tx_batch(payloads, 7, 2, 3, 14, 5, key_senders=[0] * 90)
    assert len(batch) == 1 and len(drops) == 89 and "on the key of 0" in drops[0]


def test_replayed_and_reordered_sequence_numbers_are_refused():
    guard = m.SeqGuard()
    assert guard.accept(3, 10) and guard.accept(3, 11) and guard.accept(4, 1)
    assert not guard.accept(3, 11) and not guard.accept(3, 5)  # replayed, out of order
    assert guard.accept(3, 11, allow_equal=True)  # the same message forwarded again
    assert guard.rejected == 2
    # A restarted process starts above what it sent before.
    before = m.first_seq() + 1000
    assert m.first_seq() > before - 1000


@pytest.mark.parametrize("allow_equal", [False, True])
def test_accept_many_is_accept_in_turn(allow_equal):
    rng = np.random.default_rng(4)
    senders, seqs = rng.integers(0, 4, 300), rng.integers(0, 40, 300)
    one, many = m.SeqGuard(), m.SeqGuard()
    expected = [one.accept(int(i), int(q), allow_equal) for i, q in zip(senders, seqs, strict=True)]
    assert many.accept_many(senders, seqs, allow_equal).tolist() == expected
    assert many.rejected == one.rejected > 0 and many.seen() == one.seen()


def test_accept_many_takes_any_sender_as_accept_does():
    """Robots' ids beyond the table grow it; ids it cannot hold (the services' negative ones,
    huge ones) are judged one by one; a later call sees what an earlier one accepted."""
    guard = m.SeqGuard()
    first = guard.accept_many(np.array([3, 700, 3]), np.array([5, 1, 5]), allow_equal=False)
    assert first.tolist() == [True, True, False]
    odd = guard.accept_many(np.array([-2, 1 << 40, 700]), np.array([9, 9, 2]), allow_equal=False)
    assert odd.tolist() == [True, True, True]
    assert guard.accept(700, 2, allow_equal=True) and not guard.accept(-2, 9)
    again = guard.accept_many(np.array([3, 700, -2]), np.array([5, 2, 10]), allow_equal=True)
    assert again.tolist() == [True, True, True]
    assert guard.seen() == {3: 5, 700: 2, -2: 10, 1 << 40: 9} and guard.rejected == 2
    assert guard.accept_many(np.array([], dtype=np.int64), np.array([]), True).tolist() == []


@pytest.mark.parametrize("allow_equal", [False, True])
def test_accept_distinct_is_accept_for_a_rounds_senders(allow_equal):
    rng = np.random.default_rng(6)
    one, distinct = m.SeqGuard(), m.SeqGuard()
    for _ in range(50):  # rounds of commands, each robot at most once
        senders = rng.permutation(300)[: rng.integers(0, 40)]
        seqs = rng.integers(0, 60, len(senders))
        expected = [
            one.accept(int(i), int(q), allow_equal) for i, q in zip(senders, seqs, strict=True)
        ]
        assert distinct.accept_distinct(senders, seqs, allow_equal).tolist() == expected
    assert distinct.rejected == one.rejected > 0 and distinct.seen() == one.seen()


@pytest.mark.parametrize("tick", [5, None])
def test_a_rounds_commands_at_once_are_what_decode_takes_one_by_one(tick):
    rng = np.random.default_rng(8)
    good = [m.encode_cmd(r, 5, 1.0 + r, 40 + r, rng.normal(size=3)) for r in range(30)]
    senders = np.arange(30)
    for trial in range(400):
        payloads = []
        for p in good:
            raw = bytearray(p)
            if rng.random() < 0.3:  # harm some of them
                raw[rng.integers(0, len(raw))] = rng.integers(0, 256)
            payloads.append(bytes(raw))
        ok, accel, seqs = m.decode_cmd_batch(payloads, senders, tick, 3)
        for j, payload in enumerate(payloads):
            cmd, _ = m.decode(payload, "cmd", sender=j, dim=3)
            takes = cmd is not None and (tick is None or cmd.header.tick == tick)
            assert ok[j] == takes, (trial, j)
            if takes:
                assert seqs[j] == cmd.header.seq and accel[j].tolist() == cmd.accel.tolist()
    assert m.decode_cmd_batch(good[:2] + [good[2] + b"\0"], senders[:3], tick, 3) is None


def _bundle(payloads, tick=7, seq=5):
    return m.encode(m.Rx(m.Header(m.RADIO, tick, 2.5, seq), tuple(payloads)))


def test_a_bundle_reads_its_records_in_place_as_decode_tx_batch_does():
    payloads = [_tx(s, group=s % 5, seq=10 + s) for s in range(12)]
    header, batch, drops = m.decode_rx_batch(_bundle(payloads), 7, 2, 3, 14, 5)
    ref, ref_drops = m.decode_tx_batch(payloads, 7, 2, 3, 14, 5)
    assert header == m.Header(m.RADIO, 7, 2.5, 5) and drops == ref_drops == []
    assert same(batch, ref)
    header, batch, drops = m.decode_rx_batch(_bundle([]), 7, 2, 3, 14, 5)
    assert header.tick == 7 and len(batch) == 0 and drops == []


def test_a_bundle_with_bad_records_drops_just_those():
    payloads = [_tx(0), b"\x93garbage", _tx(1, tick=3), _tx(2), _tx(0)]
    header, batch, drops = m.decode_rx_batch(_bundle(payloads), 7, 2, 3, 14, 5)
    assert header is not None and list(batch.ids) == [0, 2]
    assert len(drops) == 3 and any("bytes for a record" in d for d in drops)
    assert any("tick 3" in d for d in drops) and any("twice" in d for d in drops)
    # An older tick is kept when the window allows it (a delayed radio).
    _, batch, _ = m.decode_rx_batch(_bundle(payloads), 7, 2, 3, 14, 5, oldest_tick=3)
    assert list(batch.ids) == [0, 1, 2]


def test_a_signed_bundle_keeps_only_the_records_with_a_valid_tag():
    signer, stranger = m.Signer(b"k" * 32), m.Signer(b"x" * 32)
    payloads = [signer.sign(_tx(0)), stranger.sign(_tx(1)), signer.sign(_tx(2)), _tx(3)]
    _, batch, drops = m.decode_rx_batch(_bundle(payloads), 7, 2, 3, 14, 5, signer=signer)
    assert list(batch.ids) == [0, 2] and drops == ["tx: no valid authentication tag"] * 2


def test_bad_mocap_and_rx_records_are_dropped_with_a_reason():
    mocap = m.encode(m.Mocap(H, np.array([1.0, 2.0]), np.array([0.1, 0.2])))
    flagged = bytearray(mocap)
    flagged[6:8] = (7).to_bytes(2, "little")
    nan = bytearray(mocap)
    nan[-8:] = np.array([np.inf]).tobytes()
    bundle = _bundle([_tx(0), _tx(1)])
    many = bytearray(bundle)
    many[12:16] = (5000).to_bytes(4, "little")
    old = bytearray(bundle)
    old[4:6] = (1).to_bytes(2, "little")
    cases = [
        (mocap[:30], "mocap", "not a mocap record"),
        (mocap[:-8], "mocap", "bytes for D=2"),
        (bytes(flagged), "mocap", "flags 7"),
        (bytes(nan), "mocap", "not finite"),
        (m.encode(m.Mocap(H, np.zeros(3), None)), "mocap", "expected (2,)"),
        (bundle[:20], "rx", "not an rx record"),
        (bundle[:-1], "rx", "do not add up"),
        (bytes(many), "rx", "more than 1024"),
        (bytes(old), "rx", "schema 1"),
        (mocap, "rx", "not an rx record"),
    ]
    for payload, kind, reason in cases:
        got, why = m.decode(payload, kind, sender=None if kind == "rx" else 3, dim=2)
        assert got is None and reason in why, (reason, why)
        if kind == "rx":
            header, batch, drops = m.decode_rx_batch(payload, 7, 2, 3, 14, 5)
            assert header is None and batch is None and reason in drops[0]
    got, why = m.decode(mocap, "mocap", sender=4)
    assert got is None and "does not match its key" in why


def test_bad_cmd_records_are_dropped_with_a_reason():
    cmd = m.encode(m.Cmd(H, np.array([0.5, -1.0])))
    flagged = bytearray(cmd)
    flagged[6:8] = (1).to_bytes(2, "little")
    nan = bytearray(cmd)
    nan[-8:] = np.array([np.nan]).tobytes()
    cases = [
        (cmd[:30], "not a cmd record"),
        (cmd[:-8], "bytes for D=2"),
        (bytes(flagged), "flags 1"),
        (bytes(nan), "accel: not finite"),
        (m.encode(m.Cmd(H, np.zeros(3))), "expected (2,)"),
        (m.encode(SAMPLES["mocap"]), "not a cmd record"),
        (m.encode(SAMPLES["status"]), "not a cmd record"),
    ]
    for payload, reason in cases:
        got, why = m.decode(payload, "cmd", sender=3, dim=2)
        assert got is None and reason in why, (reason, why)
    got, why = m.decode(cmd, "cmd", sender=4)
    assert got is None and "does not match its key" in why


@pytest.mark.parametrize(
    ("field", "value"), [("sender", -17), ("tick", -1), ("seq", -1), ("tick", 2**53 + 1)]
)
@pytest.mark.parametrize("kind", ["mocap", "cmd", "rx"])
def test_a_binary_record_whose_header_integer_is_out_of_range_is_dropped_naming_it(
    kind, field, value
):
    fields = {"sender": H.sender, "tick": H.tick, "seq": H.seq} | {field: value}
    header = m.Header(fields["sender"], fields["tick"], H.stamp_s, fields["seq"])
    message = {
        "mocap": m.Mocap(header, np.zeros(2), np.zeros(2)),
        "cmd": m.Cmd(header, np.zeros(2)),
        "rx": m.Rx(header, ()),
    }[kind]
    got, why = m.decode(m.encode(message), kind, dim=2)
    assert got is None and why.startswith(f"{field}: {value} is not an integer"), why


def _corrupt(raw: bytes, field: str, value) -> bytes:
    row = np.frombuffer(raw, records._tx_dtype(2, 3, 14, 5)).copy()
    row[field] = value
    return row.tobytes()


@pytest.mark.parametrize(
    ("field", "value", "reason"),
    [
        ("sender", -4, "sender not in [0, "),
        ("group", 5000, "group not in [0, "),
        ("seq", -1, "seq not in [0, "),
        ("stamp", np.nan, "not finite"),
        ("schema", 1, "wrong schema"),
        ("w", 4, "shapes differ"),
    ],
)
def test_the_compiled_check_refuses_each_bad_field_and_the_numpy_one_names_it(field, value, reason):
    payloads = [_tx(s, seq=s + 1) for s in range(5)]
    fast, _ = m.decode_tx_batch(payloads, 7, 2, 3, 14, 5)
    assert isinstance(fast.pos, np.ndarray) and not fast.pos.flags.owndata  # views: the fast path
    payloads[2] = _corrupt(payloads[2], field, value)
    batch, drops = m.decode_tx_batch(payloads, 7, 2, 3, 14, 5)
    assert list(batch.ids) == [0, 1, 3, 4] and len(drops) == 1 and reason in drops[0]
    for name in ("ids", "groups", "pos", "vel", "blocks", "group_blocks", "seqs", "stamps"):
        np.testing.assert_array_equal(getattr(batch, name), getattr(fast, name)[[0, 1, 3, 4]])


@pytest.mark.parametrize("with_vel", [True, False])
def test_the_coordinator_s_poses_at_once_are_each_robot_s_pose(with_vel):
    pos, vel = RNG.normal(size=(5, 3)), RNG.normal(size=(5, 3)) if with_vel else None
    header = m.Header(m.COORDINATOR, 41, 12.5, 700)
    poses = m.encode_mocaps(header, pos, vel)
    assert len(poses) == 5
    for i, payload in enumerate(poses):  # decoded by the header's struct, not the batch's dtype
        got, why = m.decode(payload, "mocap", sender=m.COORDINATOR, dim=3)
        assert why is None and got.header == m.Header(m.COORDINATOR, 41, 12.5, 700 + i)
        assert np.array_equal(got.pos, pos[i])
        assert got.vel is None if vel is None else np.array_equal(got.vel, vel[i])
    assert m.encode_mocaps(header, pos[:0], None if vel is None else vel[:0]) == []


@pytest.mark.parametrize("count", [0, 1, 2, 5])
def test_an_rx_record_of_one_size_of_payloads_is_the_one_encode_makes(count):
    peers = tuple(bytes([j]) * 24 for j in range(count))
    rx = m.Rx(m.Header(m.RADIO, 7, 1.5, 3), peers)
    assert m.encode_rx(m.RADIO, 7, 1.5, 3, peers, 24) == m.encode(rx)
    mixed = (*peers, b"odd")
    assert m.decode(m.encode(m.Rx(rx.header, mixed)), "rx")[0].peers == mixed


def _edges(lo: int, hi: int, kind: str):
    """(value, in range) at and just past each end of a range, where the field can hold it."""
    info = np.iinfo(np.dtype(kind))
    for value, ok in ((lo, True), (hi, True), (lo - 1, False), (hi + 1, False)):
        if info.min <= value <= info.max:
            yield value, ok


TX_EDGES = [
    (name, value, ok)
    for name, kind, check in wire.TX_FIELDS
    if isinstance(check, tuple)
    for value, ok in _edges(*check, kind)
]
RECORD_EDGES = [
    (name, value, ok)
    for name, kind, check in wire.RECORD_FIELDS
    if isinstance(check, tuple)
    for value, ok in _edges(*check, kind)
]


@pytest.mark.parametrize(("field", "value", "ok"), TX_EDGES)
def test_every_tx_check_holds_a_field_to_the_range_the_layout_table_declares(field, value, ok):
    payloads = [_tx(s, seq=s + 1) for s in (5, 6, 7)]
    payloads[1] = _corrupt(payloads[1], field, value)
    window = {"tick": wire.MAX_INT, "oldest_tick": 0}
    one, why = m.decode(payloads[1], "tx", dim=2)
    rows = np.frombuffer(b"".join(payloads), records._tx_dtype(2, 3, 14, 5))
    compiled = records._tx_batch_all_good(rows, wire.MAX_INT, 0, (2, 3, 14, 5))
    batch, drops = m.decode_tx_batch(
        payloads, dim=2, exchanges=3, n_features=14, n_groups=5, **window
    )
    bundle = m.encode_rx(m.RADIO, 7, 1.5, 3, tuple(payloads), len(payloads[0]))
    _, whole, rx_drops = m.decode_rx_batch(
        bundle, dim=2, exchanges=3, n_features=14, n_groups=5, **window
    )
    if ok:  # the single decode, the numpy batch, the compiled batch and the rx bundle take it
        assert why is None and getattr(one.header, field, None) in (None, value)
        assert compiled is not None and len(batch) == 3 and drops == []
        assert len(whole) == 3 and rx_drops == []
    else:  # and each refuses it, naming the field
        assert one is None and why.startswith(f"tx: {field} not in "), why
        assert compiled is None
        assert list(batch.ids) == [5, 7] and drops[0].startswith(f"tx: {field} not in "), drops
        assert list(whole.ids) == [5, 7] and rx_drops == drops


@pytest.mark.parametrize(("field", "value", "ok"), RECORD_EDGES)
def test_every_header_check_holds_a_field_to_the_range_the_layout_table_declares(field, value, ok):
    cmd = m.encode(m.Cmd(H, np.ones(2)))
    row = np.frombuffer(cmd, records._vector_dtype(2, 1)).copy()
    row[field] = value
    got, why = m.decode(row.tobytes(), "cmd", dim=2)
    batch = m.decode_cmd_batch(
        [cmd, row.tobytes()], np.array([H.sender, row["sender"][0]]), None, 2
    )
    assert batch is not None and batch[0][0]
    if ok:
        assert why is None and getattr(got.header, field) == value and batch[0][1]
    else:
        assert got is None and why.startswith(f"{field}: {value} is not an integer"), why
        assert not batch[0][1]
