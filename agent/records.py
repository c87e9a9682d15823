"""The four binary records of every robot's every tick: tx, mocap, rx and cmd, their encoders,
their decoders (one record, or a whole bundle at once) and the records agent.lane's compiled
calls write in place. Their header layouts are agent.wire's tables.
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass

import numpy as np

from agent.signing import Signer
from agent.wire import (
    COORDINATOR,
    FLOAT,
    MAGIC,
    MAX_ARRAY_ELEMENTS,
    MAX_DIM,
    MAX_PEERS,
    RADIO,
    RECORD_FIELDS,
    RECORD_HEADER,
    RECORD_LIMITS,
    RECORD_OFFSET,
    SCHEMA,
    TX_FIELDS,
    TX_HEADER,
    TX_LIMITS,
    Cmd,
    DropError,
    Header,
    Mocap,
    Rx,
    Tx,
    TxBatch,
    all_finite,
    checked_int,
    record_struct,
)

# The tx message is a fixed binary record, not msgpack: an agent decodes up to ~100 of them per
# tick, and a bundle of records of one shape decodes in one numpy call (a msgpack map per peer
# is a Python call tree each). Little-endian: a 48-byte header whose fields are all aligned to their
# size (the compiled check, agent.kernel.tx_records_ok, reads it as six 8-byte words), then
# float64 pos (D), vel (D), blocks (K·F) and group blocks (K·W·(D+1), W = 0 without the group
# relay).
TX_MAGIC = MAGIC["tx"]
_TX_HEADER = TX_HEADER
TX_TICK_OFFSET = _TX_HEADER.fields["tick"][1]
_TX_HEAD = record_struct(TX_FIELDS)  # to write a record's header in one call


def _first_word(magic: bytes) -> int:
    """A binary record's first 8 bytes as an int64: its magic, the schema, and the two bytes
    after it zero (tx: reserved; rx: its flags), as the compiled checks compare them."""
    return int(np.frombuffer(magic + SCHEMA.to_bytes(2, "little") + bytes(2), "<i8")[0])


_TX_FIRST_WORD = _first_word(TX_MAGIC)


def _tx_floats(dim: int, k: int, f: int, w: int) -> int:
    return 2 * dim + k * f + k * w * (dim + 1)


@functools.lru_cache(maxsize=64)
def _tx_dtype(dim: int, k: int, f: int, w: int) -> np.dtype:
    return np.dtype(_TX_HEADER.descr + [("x", "<f8", (_tx_floats(dim, k, f, w),))])


def _encode_tx(msg: Tx) -> bytes:
    h = msg.header
    k, f = msg.blocks.shape
    g = msg.group_blocks
    w = 0 if g is None else g.shape[1]
    fields = (h.sender, msg.group, h.tick, h.stamp_s, h.seq, len(msg.pos), k, f, w)
    head = _TX_HEAD.pack(TX_MAGIC, SCHEMA, 0, *fields)
    parts = [msg.pos, msg.vel, msg.blocks.ravel()] + ([] if g is None else [g.ravel()])
    return head + np.concatenate(parts).astype(FLOAT, copy=False).tobytes()


def _tx_checks(rows: np.ndarray, shape: tuple[int, int, int, int]) -> list:
    """(bad mask, reason) of each check of tx records, vectorized over records."""
    dim, k, f, w = shape
    return [
        (rows["magic"] != TX_MAGIC, "not a tx record"),
        (rows["schema"] != SCHEMA, "wrong schema"),
        (
            (rows["dim"] != dim) | (rows["k"] != k) | (rows["f"] != f) | (rows["w"] != w),
            f"shapes differ from D={dim} K={k} F={f} W={w}",
        ),
        *_range_checks(rows, TX_LIMITS),
        (~np.isfinite(rows["stamp"]) | ~np.isfinite(rows["x"]).all(axis=1), "not finite"),
    ]


def _range_checks(rows: np.ndarray, ranges: dict[str, tuple[int, int]]) -> list:
    """(bad mask, reason) of each integer field held to its range (agent.wire's tables)."""
    return [
        ((rows[name] < lo) | (rows[name] > hi), f"{name} not in [{lo}, {hi}]")
        for name, (lo, hi) in ranges.items()
    ]


def _reasons(checks: list, n: int) -> list[str | None]:
    """Why each record is bad (the first check it fails), None where it is good."""
    why: list[str | None] = [None] * n
    for bad, reason in checks:
        for i in np.flatnonzero(bad):
            why[i] = why[i] or f"tx: {reason}"
    return why


def _tx_rows(rows: np.ndarray, shape: tuple[int, int, int, int]) -> list[str | None]:
    """Why each decoded tx record is bad (None where it is good)."""
    return _reasons(_tx_checks(rows, shape), len(rows))


def _decode_tx(payload: bytes, sender: int | None, dim: int | None) -> Tx:
    if len(payload) < _TX_HEADER.itemsize or payload[:4] != TX_MAGIC:
        raise DropError("tx: not a tx record")
    head = np.frombuffer(payload, _TX_HEADER, count=1)[0]
    shape = (int(head["dim"]), int(head["k"]), int(head["f"]), int(head["w"]))
    if _tx_floats(*shape) > MAX_ARRAY_ELEMENTS or shape[0] == 0 or shape[1] == 0:
        raise DropError(f"tx: absurd shape {shape}")
    if dim is not None and shape[0] != dim:
        raise DropError(f"tx: dimension {shape[0]}, expected {dim}")
    dtype = _tx_dtype(*shape)
    if len(payload) != dtype.itemsize:
        raise DropError(f"tx: {len(payload)} bytes for a record of {dtype.itemsize}")
    row = np.frombuffer(payload, dtype)
    why = _tx_rows(row, shape)[0]
    if why:
        raise DropError(why)
    r = row[0]
    if sender is not None and int(r["sender"]) != sender:
        raise DropError(f"sender {int(r['sender'])} does not match its key ({sender})")
    d, k, f, w = shape
    x = r["x"]
    return Tx(
        Header(int(r["sender"]), int(r["tick"]), float(r["stamp"]), int(r["seq"])),
        int(r["group"]),
        x[:d].copy(),
        x[d : 2 * d].copy(),
        x[2 * d : 2 * d + k * f].reshape(k, f).copy(),
        x[2 * d + k * f :].reshape(k, w, d + 1).copy() if w else None,
    )


def decode_tx_batch(
    payloads: tuple[bytes, ...] | list[bytes],
    tick: int,
    dim: int,
    exchanges: int,
    n_features: int,
    n_groups: int | None,
    oldest_tick: int | None = None,
    key_senders: list[int] | None = None,
    signer: Signer | None = None,
) -> tuple[TxBatch, list[str]]:
    """The tx records of one bundle as arrays, and why each dropped one was dropped.

    The same checks as `decode(payload, "tx", dim=dim)` plus the expected tick and block
    shapes, in one numpy pass over the bundle. A sender heard twice counts once (the first
    payload stands). Records of ticks oldest_tick..tick are kept (a delayed radio), older or
    newer ones dropped. With key_senders (the ids the payloads' keys name, when read straight
    off `tx/<id>`), a record whose sender differs from its key's is dropped. With a signer, each
    record must carry its sender's valid tag (the radio forwards them untouched).
    """
    shape = (dim, exchanges, n_features, 0 if n_groups is None else n_groups)
    rows, where, drops = _tx_records(payloads, _tx_dtype(*shape), signer)
    return _tx_batch(rows, where, drops, tick, shape, oldest_tick, key_senders)


def _tx_batch_all_good(
    rows: np.ndarray, tick: int, oldest: int, shape: tuple[int, int, int, int]
) -> TxBatch | None:
    """The batch of records that all pass every check, as views of them, checked by one
    compiled call; None when any record fails one (the caller then works out why)."""
    from agent import kernel  # numba: only the processes that decode bundles load it

    m, width = len(rows), rows.dtype.itemsize // 8
    if m == 0 or rows.dtype.itemsize % 8:
        return None
    words = np.frombuffer(rows.data, "<i8")
    if not words.flags.aligned:
        return None
    floats = words.view(FLOAT)
    ints = np.empty((3, m), np.int64)  # sender, group, seq
    first, shape_word = _TX_FIRST_WORD, _tx_shape_word(shape)
    if not kernel.tx_records_ok(words, floats, 0, m, width, first, shape_word, tick, oldest, ints):
        return None
    return _batch_view(floats, ints, shape)


def _batch_view(floats: np.ndarray, ints: np.ndarray, shape: tuple[int, int, int, int]) -> TxBatch:
    """The TxBatch of M checked tx records, the last M·width words of floats, as views of them;
    ints (3, M): their senders, groups and sequence numbers."""
    d, k, f, w = shape
    m = ints.shape[1]
    width = _tx_dtype(*shape).itemsize // 8
    rows = floats[len(floats) - m * width :].reshape(m, width)
    x = rows[:, _TX_HEADER.itemsize // 8 :]
    return TxBatch(
        ints[0],
        ints[1],
        x[:, :d],
        x[:, d : 2 * d],
        x[:, 2 * d : 2 * d + k * f].reshape(m, k, f),
        None if w == 0 else x[:, 2 * d + k * f :].reshape(m, k, w, d + 1),
        ints[2],
        rows[:, _TX_HEADER.fields["stamp"][1] // 8],
    )


@functools.lru_cache(maxsize=64)
def _tx_shape_word(shape: tuple[int, int, int, int]) -> int:
    """The header's last 8 bytes (dim, k, f, w) as a little-endian int64."""
    return int(np.array(shape, "<u2").view("<i8")[0])


def _tx_records(payloads, dtype: np.dtype, signer: Signer | None):
    """The records of the right size as one array, their indices in payloads, and the drops."""
    drops: list[str] = []
    good, where = [], []
    for n, raw in enumerate(payloads):
        if signer is not None and isinstance(raw, bytes):  # each peer signed its own record
            raw = signer.verify(raw)
            if raw is None:
                drops.append("tx: no valid authentication tag")
                continue
        if isinstance(raw, bytes) and len(raw) == dtype.itemsize:
            good.append(raw)
            where.append(n)
        else:
            size = len(raw) if isinstance(raw, bytes) else type(raw).__name__
            drops.append(f"tx: {size} bytes for a record of {dtype.itemsize}")
    return np.frombuffer(b"".join(good), dtype), where, drops


def _tx_batch(
    rows: np.ndarray,
    where,
    drops: list[str],
    tick: int,
    shape: tuple[int, int, int, int],
    oldest_tick: int | None = None,
    key_senders: list[int] | None = None,
) -> tuple[TxBatch, list[str]]:
    """decode_tx_batch's checks on records already read into rows (where: their indices in the
    bundle, or None for all of them in order)."""
    oldest = tick if oldest_tick is None else oldest_tick
    if key_senders is None and not drops:
        fast = _tx_batch_all_good(rows, tick, oldest, shape)
        if fast is not None:
            return fast, drops
    ticks, senders = rows["tick"], rows["sender"]
    checks = _tx_checks(rows, shape)
    off_window = (ticks < oldest) | (ticks > tick)
    off_key = np.zeros(len(rows), dtype=bool)
    if key_senders is not None:
        picked = range(len(rows)) if where is None else where
        keyed = np.array([key_senders[n] for n in picked], dtype=np.int64)
        off_key = senders != keyed
    bad = np.logical_or.reduce([*(c[0] for c in checks), off_window, off_key])
    good_senders = senders[~bad]
    twice = len(np.unique(good_senders)) < len(good_senders)
    if bad.any() or twice:  # the slow path, for bundles with bad records: say why
        why = _reasons(checks, len(rows))
        for i in np.flatnonzero(off_window):
            why[i] = why[i] or f"tx: tick {int(ticks[i])}, expected {oldest}..{tick}"
        for i in np.flatnonzero(off_key):
            why[i] = why[i] or f"tx: sender {int(senders[i])} on the key of {keyed[i]}"
        seen: set[int] = set()
        for i, sender in enumerate(senders.tolist()):
            if why[i] is None:
                if sender in seen:
                    why[i] = f"tx: sender {sender} twice in one bundle"
                seen.add(sender)
        keep = np.array([w is None for w in why], dtype=bool)
        drops += [w for w in why if w is not None]
    else:
        keep = ~bad
    rows = rows[keep]
    d, k, f, w = shape
    x, m = rows["x"], len(rows)
    return (
        TxBatch(
            rows["sender"].astype(np.int64),
            rows["group"].astype(np.int64),
            x[:, :d],
            x[:, d : 2 * d],
            x[:, 2 * d : 2 * d + k * f].reshape(m, k, f),
            None if w == 0 else x[:, 2 * d + k * f :].reshape(m, k, w, d + 1),
            rows["seq"].astype(np.int64),
            rows["stamp"].astype(float),
        ),
        drops,
    )


# Mocap and rx are fixed binary records too (little-endian, 8-byte aligned), both with the
# 40-byte header _HEAD. Mocap: then float64 pos (D), with flag bit 1 vel (D), with flag bit 2 the
# heading (D, a unit vector), in that order. Rx: then the
# byte length of each of its `count` tx payloads (uint32, padded to 8 bytes), then the payloads
# one after another: a bundle of equal records is read by numpy where it lies, without copying.
MOCAP_MAGIC, RX_MAGIC, CMD_MAGIC = MAGIC["mocap"], MAGIC["rx"], MAGIC["cmd"]
_HEAD = record_struct(RECORD_FIELDS)
_STAMP = struct.Struct("<d")
(_SENDER_LO, _SENDER_HI), (_TICK_LO, _TICK_HI), (_SEQ_LO, _SEQ_HI) = (
    RECORD_LIMITS[name] for name in ("sender", "tick", "seq")
)


def record_stamp(payload: bytes) -> float:
    """The stamp of a mocap, rx or cmd record that has been checked."""
    return _STAMP.unpack_from(payload, RECORD_OFFSET["stamp"])[0]


_NOT_A = {
    MOCAP_MAGIC: "mocap: not a mocap record",
    RX_MAGIC: "rx: not an rx record",
    CMD_MAGIC: "cmd: not a cmd record",
}
_KIND = {magic: why.split(":")[0] for magic, why in _NOT_A.items()}


def _binary_header(payload: bytes, magic: bytes, sender: int | None) -> tuple[Header, int, int]:
    """The header of a mocap, rx or cmd record, checked, and its two small fields (tx records
    are checked in bulk)."""
    if len(payload) < _HEAD.size or payload[:4] != magic:
        raise DropError(_NOT_A[magic])
    _, schema, small, who, size, tick, stamp, seq = _HEAD.unpack_from(payload)
    if schema != SCHEMA:
        raise DropError(f"schema {schema}, expected {SCHEMA}")
    if not math.isfinite(stamp):
        raise DropError("stamp: not a finite float")
    if (
        _SENDER_LO <= who <= _SENDER_HI
        and _TICK_LO <= tick <= _TICK_HI
        and _SEQ_LO <= seq <= _SEQ_HI
    ):
        header = Header(who, tick, stamp, seq)  # struct gave ints: in range is all to check
    else:  # the field that is out of range, named
        header = Header(
            checked_int(who, "sender", _SENDER_LO, _SENDER_HI),
            checked_int(tick, "tick", _TICK_LO, _TICK_HI),
            stamp,
            checked_int(seq, "seq", _SEQ_LO, _SEQ_HI),
        )
    if sender is not None and header.sender != sender:
        raise DropError(f"sender {header.sender} does not match its key ({sender})")
    return header, small, size


def _encode_mocap(msg: Mocap) -> bytes:
    vel = None if msg.vel is None else np.asarray(msg.vel, dtype=FLOAT)[None]
    heading = None if msg.heading is None else np.asarray(msg.heading, dtype=FLOAT)[None]
    return encode_mocaps(msg.header, np.asarray(msg.pos, dtype=FLOAT)[None], vel, heading)[0]


@functools.lru_cache(maxsize=8)
def _vector_dtype(dim: int, vectors: int) -> np.dtype:
    """A mocap or cmd record as a numpy record: _HEAD's fields, then `vectors` vectors of D
    numbers (mocap: pos, and vel if flagged; cmd: accel)."""
    return np.dtype([*RECORD_HEADER.descr, ("x", "<f8", (vectors * dim,))])


def encode_mocaps(
    header: Header, pos: np.ndarray, vel: np.ndarray | None, heading: np.ndarray | None = None
) -> list[bytes]:
    """The mocap records of M robots at once, pos (M, D), vel (M, D) or None and heading
    (M, D) unit vectors or None, the header's sequence number counting up from one robot to
    the next (header.seq for the first): the coordinator's every tick, and encode(Mocap(...))
    for one."""
    m, dim = pos.shape
    parts = [a for a in (pos, vel, heading) if a is not None]
    rows = np.zeros(m, _vector_dtype(dim, len(parts)))
    flags = (vel is not None) | (heading is not None) << 1
    rows["magic"], rows["schema"], rows["flags"] = MOCAP_MAGIC, SCHEMA, flags
    rows["sender"], rows["size"], rows["tick"] = header.sender, dim, header.tick
    rows["stamp"], rows["seq"] = header.stamp_s, header.seq + np.arange(m)
    rows["x"] = np.concatenate(parts, axis=1)
    data, size = rows.tobytes(), rows.dtype.itemsize
    return [data[i * size : (i + 1) * size] for i in range(m)]


def _vector_record(
    payload: bytes, magic: bytes, sender: int | None, dim: int | None, flag_max: int, name: str
) -> tuple[Header, int, int, np.ndarray]:
    """A mocap or cmd record checked: its header, flags, D and its 1 + (set bits of flags)
    vectors of D numbers (name: the first one's, for the reasons)."""
    header, flags, n = _binary_header(payload, magic, sender)
    kind = _KIND[magic]
    if not 0 < n <= MAX_DIM or not 0 <= flags <= flag_max:
        raise DropError(f"{kind}: dimension {n} or flags {flags} out of range")
    if dim is not None and n != dim:
        raise DropError(f"{name}: shape ({n},), expected ({dim},)")
    if len(payload) != _HEAD.size + 8 * n * (1 + flags.bit_count()):
        raise DropError(f"{kind}: {len(payload)} bytes for D={n}")
    values = np.frombuffer(payload, FLOAT, offset=_HEAD.size)
    if not all_finite(values):
        raise DropError(f"{name}: not finite")
    return header, flags, n, values


def _decode_mocap(payload: bytes, sender: int | None, dim: int | None) -> Mocap:
    header, flags, n, values = _vector_record(payload, MOCAP_MAGIC, sender, dim, 3, "pos")
    vel = values[n : 2 * n] if flags & 1 else None
    heading = None
    if flags & 2:
        heading = values[-n:]
        if abs(float(heading @ heading) - 1.0) > 1e-6:
            raise DropError("heading: not a unit vector")
    return Mocap(header, values[:n], vel, heading)


def _encode_cmd(msg: Cmd) -> bytes:
    h = msg.header
    return encode_cmd(h.sender, h.tick, h.stamp_s, h.seq, np.asarray(msg.accel, dtype=FLOAT))


@functools.lru_cache(maxsize=MAX_DIM)
def _cmd_record(dim: int) -> struct.Struct:
    return record_struct(RECORD_FIELDS, f"{dim}d")


def encode_cmd(sender: int, tick: int, stamp_s: float, seq: int, accel: np.ndarray) -> bytes:
    """encode(Cmd(Header(sender, tick, stamp_s, seq), accel)) in one call, without the
    message's objects: an agent's command path, run right after each pose."""
    values = accel.tolist()
    dim = len(values)
    return _cmd_record(dim).pack(CMD_MAGIC, SCHEMA, 0, sender, dim, tick, stamp_s, seq, *values)


def decode_cmd_batch(
    payloads: list[bytes], senders: np.ndarray, tick: int | None, dim: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The commands of one round at once, in a few numpy passes: (ok, accel, seqs), ok[j]
    whether decode(payloads[j], "cmd", sender=senders[j], dim=dim) takes payloads[j] and
    (unless tick is None) it is of `tick`; accel (M, D) and seqs (M,) of every record (those
    of the others mean nothing). None when the payloads are not all of a command's size: the
    caller then decodes them one by one. The sim server's every tick, where a decode per
    command would cost a large swarm's round milliseconds."""
    dtype = _vector_dtype(dim, 1)
    blob = b"".join(payloads)
    if len(blob) != dtype.itemsize * len(payloads):
        return None
    rows = np.frombuffer(blob, dtype)
    ok = (rows["magic"] == CMD_MAGIC) & (rows["schema"] == SCHEMA) & (rows["flags"] == 0)
    ok &= (rows["sender"] == senders) & (rows["size"] == dim)
    for bad, _ in _range_checks(rows, RECORD_LIMITS):
        ok &= ~bad
    ok &= np.isfinite(rows["stamp"]) & np.isfinite(rows["x"]).all(axis=1)
    if tick is not None:
        ok &= rows["tick"] == tick
    return ok, rows["x"], rows["seq"]


def _decode_cmd(payload: bytes, sender: int | None, dim: int | None) -> Cmd:
    header, _, _, accel = _vector_record(payload, CMD_MAGIC, sender, dim, 0, "accel")
    return Cmd(header, accel)


def _encode_rx(msg: Rx) -> bytes:
    h = msg.header
    return encode_rx(h.sender, h.tick, h.stamp_s, h.seq, msg.peers)


def encode_rx(
    sender: int,
    tick: int,
    stamp_s: float,
    seq: int,
    peers: tuple[bytes, ...],
    size: int | None = None,
) -> bytes:
    """encode(Rx(Header(sender, tick, stamp_s, seq), peers)) without the message's objects:
    the radio's every bundle. `size`: the one size of all the peers' payloads, when the caller
    knows it (tx records without tags, one tick's for every bundle of it); their lengths' bytes
    are then made once per count and size."""
    count = len(peers)
    head = _HEAD.pack(RX_MAGIC, SCHEMA, 0, sender, count, tick, stamp_s, seq)
    lengths = _rx_lengths(count, size) if size is not None else _pack_lengths(map(len, peers))
    return b"".join((head, lengths, *peers))


def _pack_lengths(lengths) -> bytes:
    """An rx record's lengths as uint32, padded to 8 bytes."""
    lengths = tuple(lengths)
    count = len(lengths)
    return struct.pack(f"<{count + count % 2}I", *lengths, *[0] * (count % 2))


@functools.lru_cache(maxsize=4096)
def _rx_lengths(count: int, size: int) -> bytes:
    """The lengths of `count` payloads of `size` bytes each, made once."""
    return _pack_lengths((size,) * count)


def _rx_parts(payload: bytes, sender: int | None) -> tuple[Header, np.ndarray, int]:
    """An rx record's header, the lengths of its payloads and where the first one starts."""
    header, _, count = _binary_header(payload, RX_MAGIC, sender)
    if count > MAX_PEERS:
        raise DropError(f"peers: {count} is more than {MAX_PEERS}")
    start = _HEAD.size + 4 * (count + count % 2)
    if len(payload) < start:
        raise DropError(f"rx: {len(payload)} bytes cannot hold {count} lengths")
    lengths = np.frombuffer(payload, "<u4", count=count, offset=_HEAD.size)
    if start + int(lengths.sum(dtype=np.int64)) != len(payload):
        raise DropError(f"rx: the lengths of its {count} peers do not add up to its size")
    return header, lengths, start


def _decode_rx(payload: bytes, sender: int | None) -> Rx:
    header, lengths, start = _rx_parts(payload, sender)
    ends = start + np.cumsum(lengths, dtype=np.int64)
    spans = zip((ends - lengths).tolist(), ends.tolist(), strict=True)
    return Rx(header, tuple(payload[a:b] for a, b in spans))


def decode_rx_batch(
    payload: bytes,
    tick: int,
    dim: int,
    exchanges: int,
    n_features: int,
    n_groups: int | None,
    oldest_tick: int | None = None,
    signer: Signer | None = None,
) -> tuple[Header | None, TxBatch | None, list[str]]:
    """An rx bundle straight to the arrays of its tx records: (header, batch, drops), or
    (None, None, [why]) when the bundle itself is bad. The checks are decode_tx_batch's. A
    bundle that passes them all (the common case) is checked by one compiled call and read
    where it lies; when every record has a tx record's size (no tags, no garbage), numpy reads
    them where they lie too; otherwise they are split and checked one by one."""
    shape = (dim, exchanges, n_features, 0 if n_groups is None else n_groups)
    if signer is None:
        whole = _rx_batch_whole(payload, tick, shape, tick if oldest_tick is None else oldest_tick)
        if whole is not None:
            return *whole, []
    try:
        header, lengths, start = _rx_parts(bytes(payload), RADIO)
    except DropError as bad:
        return None, None, [str(bad)]
    dtype = _tx_dtype(*shape)
    if signer is None and (lengths == dtype.itemsize).all():
        rows = np.frombuffer(payload, dtype, count=len(lengths), offset=start)
        return header, *_tx_batch(rows, None, [], tick, shape, oldest_tick)
    peers = _decode_rx(bytes(payload), RADIO).peers
    rows, where, drops = _tx_records(peers, dtype, signer)
    return header, *_tx_batch(rows, where, drops, tick, shape, oldest_tick)


_RX_FIRST_WORD = _first_word(RX_MAGIC)


def _rx_batch_whole(
    payload: bytes, tick: int, shape: tuple[int, int, int, int], oldest: int
) -> tuple[Header, TxBatch] | None:
    """An rx bundle whose header and tx records all pass every check, read by one compiled
    call (agent.kernel.rx_bundle_ok) where it lies: its header and batch. None for any other,
    which decode_rx_batch then reads piece by piece to say what is wrong. The common case: a
    bundle an agent gets every tick."""
    from agent import kernel  # numba: only the processes that decode bundles load it

    width, odd = divmod(_tx_dtype(*shape).itemsize, 8)
    if len(payload) % 8 or len(payload) < _HEAD.size or odd:
        return None
    words = np.frombuffer(payload, "<i8")
    count = (int(words[1]) >> 32) & 0xFFFFFFFF
    if not words.flags.aligned or not 0 < count <= MAX_PEERS:
        return None
    floats = words.view(FLOAT)
    ints = np.empty((3, count), np.int64)  # sender, group, seq
    tx_first, shape_word = _TX_FIRST_WORD, _tx_shape_word(shape)
    args = (_RX_FIRST_WORD, RADIO, width, tx_first, shape_word, tick, oldest, ints)
    if not kernel.rx_bundle_ok(words, floats, *args):
        return None
    header = Header(RADIO, int(words[2]), float(floats[3]), int(words[4]))
    return header, _batch_view(floats, ints, shape)


@dataclass(frozen=True)
class LaneRecords:
    """The binary records as agent.lane's two compiled calls (agent.kernel.pose_tx and
    bundle_cmd) read and write them, for one robot: its tx and cmd records with their constant
    words written (magic, schema, sender, group, shapes; the kernels fill in the rest each
    tick), the first two words of the mocap record it takes (with velocity, from the
    coordinator) and the rx bundle's layout."""

    tx: bytearray
    cmd: bytearray
    pose_first_word: int
    pose_who_dim: int
    rx_layout: np.ndarray  # rx first word, RADIO, tx first word, tx shape word, width, MAX_PEERS


def lane_records(sender: int, group: int, shape: tuple[int, int, int, int]) -> LaneRecords:
    """LaneRecords of robot `sender` in `group`, its tx records of shape (D, K, F, W)."""
    dim = shape[0]
    tx = bytearray(_tx_dtype(*shape).itemsize)
    _TX_HEAD.pack_into(tx, 0, TX_MAGIC, SCHEMA, 0, sender, group, 0, 0.0, 0, *shape)
    cmd = bytearray(_cmd_record(dim).size)
    _HEAD.pack_into(cmd, 0, CMD_MAGIC, SCHEMA, 0, sender, dim, 0, 0.0, 0)
    pose = _HEAD.pack(MOCAP_MAGIC, SCHEMA, 1, COORDINATOR, dim, 0, 0.0, 0)
    first, who_dim = np.frombuffer(pose, "<i8", count=2).tolist()
    width = _tx_dtype(*shape).itemsize // 8
    layout = [_RX_FIRST_WORD, RADIO, _TX_FIRST_WORD, _tx_shape_word(shape), width, MAX_PEERS]
    return LaneRecords(tx, cmd, first, who_dim, np.array(layout, dtype=np.int64))
