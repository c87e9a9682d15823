"""Wire messages of the runtime (DESIGN.md "Messages"), with a schema version.

Every message carries its kind, schema version, sender id, tick, send time and sequence number.
Arrays travel as little-endian float64 bytes with their shape. The four messages of every
robot's every tick (mocap, tx, rx, cmd) are fixed binary records that numpy reads in one call;
the others (status, truth) are msgpack maps. `decode` never raises: it returns the message, or
None and the reason it was dropped, so a loop can count drops and carry on.
"""

from __future__ import annotations

import functools
import hmac
import math
import struct
import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import msgpack
import numpy as np

SCHEMA = 3  # 2: mocap and rx became binary records; 3: cmd too
MAX_MESSAGE_BYTES = 1 << 20  # bigger payloads are dropped unread
MAX_ARRAY_ELEMENTS = 1 << 16
MAX_PEERS = 1024
_FLOAT = np.dtype("<f8")
# Sender ids of the processes that are not robots.
SIM_SERVER, RADIO, COORDINATOR = -1, -2, -3


class Header(NamedTuple):
    """What every message carries. A named tuple, not a frozen dataclass: an agent makes four
    a tick, and a frozen dataclass is several times dearer to make."""

    sender: int  # robot id, or SIM_SERVER / RADIO / COORDINATOR
    tick: int  # control step the content belongs to
    stamp_s: float  # send time [s; sender's monotonic clock]
    seq: int  # per-sender sequence number, strictly increasing


@dataclass(frozen=True)
class Mocap:
    """A robot's pose from motion capture: position [m], velocity [m/s] when measured."""

    header: Header
    pos: np.ndarray  # (D,)
    vel: np.ndarray | None  # (D,) or None


@dataclass(frozen=True)
class Tx:
    """An agent's broadcast at tick t: its state, and its blocks from t − 1 for its neighbours."""

    header: Header
    group: int
    pos: np.ndarray  # (D,) [m]
    vel: np.ndarray  # (D,) [m/s]
    blocks: np.ndarray  # (K, F): z^(0..K−1)(t−1)
    group_blocks: np.ndarray | None = None  # (K, W, D+1): G^(0..K−1)(t−1), with the group relay


@dataclass(frozen=True)
class Rx:
    """One bundle per receiver per tick: the raw tx payloads of its in-range peers."""

    header: Header
    peers: tuple[bytes, ...]


@dataclass(frozen=True)
class Cmd:
    """A robot's command for tick t: acceleration [m/s²; world frame]."""

    header: Header
    accel: np.ndarray  # (D,)


@dataclass(frozen=True)
class Status:
    """An agent's health: its state and its counters (dropped messages, watchdog trips...)."""

    header: Header
    state: str
    counters: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class Truth:
    """The simulator's ground truth at a tick: every robot's position and velocity."""

    header: Header
    pos: np.ndarray  # (N, D)
    vel: np.ndarray  # (N, D)


@dataclass(frozen=True)
class TxBatch:
    """The tx messages of M peers as arrays: how an agent decodes a bundle at once."""

    ids: np.ndarray  # (M,) int
    groups: np.ndarray  # (M,) int
    pos: np.ndarray  # (M, D)
    vel: np.ndarray  # (M, D)
    blocks: np.ndarray  # (M, K, F)
    group_blocks: np.ndarray | None = None  # (M, K, W, D+1)
    seqs: np.ndarray | None = None  # (M,) the senders' sequence numbers, when decoded
    stamps: np.ndarray | None = None  # (M,) their send times [s, sender's monotonic clock]

    @classmethod
    def empty(cls, dim: int, exchanges: int, n_features: int, group_shape=None) -> TxBatch:
        group = None if group_shape is None else np.zeros((0, exchanges, *group_shape))
        return cls(
            np.zeros(0, dtype=int),
            np.zeros(0, dtype=int),
            np.zeros((0, dim)),
            np.zeros((0, dim)),
            np.zeros((0, exchanges, n_features)),
            group,
        )

    @classmethod
    def from_peers(cls, peers: list) -> TxBatch:
        """From agent.core.Peer records (tests and in-process callers)."""
        return cls(
            np.array([p.robot_id for p in peers], dtype=int),
            np.array([p.group for p in peers], dtype=int),
            np.array([p.pos for p in peers]),
            np.array([p.vel for p in peers]),
            np.array([p.blocks for p in peers]),
            None
            if not peers or peers[0].group_blocks is None
            else np.array([p.group_blocks for p in peers]),
        )

    def __len__(self) -> int:
        return len(self.ids)

    def take(self, keep: np.ndarray) -> TxBatch:
        """The peers where keep (a boolean mask over them) is true."""
        pick = {f: getattr(self, f) for f in self.__dataclass_fields__}
        return TxBatch(**{f: None if v is None else v[keep] for f, v in pick.items()})


TAG_BYTES = 32  # HMAC-SHA256
KEY_ENV, KEY_FILE_ENV = "ZENSWARM_SWARM_KEY", "ZENSWARM_SWARM_KEY_FILE"


class Signer:
    """Message authentication with a swarm key: every payload carries HMAC-SHA256 over all its
    bytes (sender id and sequence number are inside them) as its last 32 bytes. It proves that
    a holder of the key sent the message; it does not hide it (no encryption)."""

    def __init__(self, key: bytes) -> None:
        if len(key) < 16:
            from agent.errors import ConfigError

            raise ConfigError(f"swarm key: {len(key)} bytes is too short (at least 16)")
        self._key = key
        self.rejected = 0

    @classmethod
    def from_environment(cls, key_file: str | None = None) -> Signer | None:
        """The swarm key of this process: key_file, else $ZENSWARM_SWARM_KEY_FILE (a path),
        else $ZENSWARM_SWARM_KEY (the key itself); None when there is none (no authentication).
        Never from a command-line value."""
        import os

        from agent.errors import ConfigError

        path = key_file or os.environ.get(KEY_FILE_ENV)
        if path:
            try:
                return cls(open(path, "rb").read().strip())
            except OSError as exc:
                raise ConfigError(f"swarm key: cannot read {path!r} ({exc.strerror})") from None
        value = os.environ.get(KEY_ENV)
        return cls(value.encode()) if value else None

    def sign(self, payload: bytes) -> bytes:
        return payload + hmac.digest(self._key, payload, "sha256")

    def verify(self, payload: bytes) -> bytes | None:
        """The payload without its tag, or None (counted) when the tag is missing or wrong."""
        if len(payload) < TAG_BYTES:
            self.rejected += 1
            return None
        body, tag = payload[:-TAG_BYTES], payload[-TAG_BYTES:]
        if hmac.compare_digest(hmac.digest(self._key, body, "sha256"), tag):
            return body
        self.rejected += 1
        return None


def seal(payload: bytes, signer: Signer | None) -> bytes:
    return payload if signer is None else signer.sign(payload)


def open_sealed(payload: bytes, signer: Signer | None) -> bytes | None:
    return payload if signer is None else signer.verify(payload)


def first_seq() -> int:
    """Where a process starts its sequence numbers: microseconds of the wall clock, so that a
    restarted process continues above what it sent before (receivers drop seq ≤ the last)."""
    return time.time_ns() // 1000


class SeqGuard:
    """Replay and reordering protection: per sender, a sequence number must exceed the last
    one accepted (or, with allow_equal, equal it: the same message forwarded again).

    Robots' ids (0 ≤ id < TABLE_IDS) keep their last number in an array, so that a bundle's
    peers are judged by one compiled pass (agent.kernel.accept_seqs) instead of a Python loop
    over them. The services' ids (−1 to
    −SERVICE_IDS) have an array of their own, services[−id − 1], which agent.lane's compiled
    calls read and write as well; any other sender is kept in a dict."""

    TABLE_IDS = 1 << 16
    SERVICE_IDS = 16

    def __init__(self) -> None:
        self.others: dict[int, int] = {}
        self.table = np.full(0, -1, dtype=np.int64)  # robot id -> last seq (-1: none yet)
        self.services = np.full(self.SERVICE_IDS, -1, dtype=np.int64)  # -id - 1 -> last seq
        self.rejected = 0

    def _room(self, top: int) -> np.ndarray:
        """The table, grown (by doubling) to hold ids up to top."""
        if top >= len(self.table):
            grown = np.full(max(64, 1 << int(top).bit_length()), -1, dtype=np.int64)
            grown[: len(self.table)] = self.table
            self.table = grown
        return self.table

    def accept(self, sender: int, seq: int, allow_equal: bool = False) -> bool:
        if 0 <= sender < self.TABLE_IDS:
            table, at = self._room(sender), sender
        elif -self.SERVICE_IDS <= sender < 0:
            table, at = self.services, -sender - 1
        else:
            table, at = None, sender
        last = self.others.get(sender, -1) if table is None else int(table[at])
        if seq > last or (allow_equal and seq == last):
            if table is None:
                self.others[sender] = seq
            else:
                table[at] = seq
            return True
        self.rejected += 1
        return False

    def accept_many(self, senders: np.ndarray, seqs: np.ndarray, allow_equal: bool) -> np.ndarray:
        """accept() for each (sender, seq) pair in turn; the mask of those accepted."""
        from agent import kernel  # numba: only the processes that decode bundles load it

        ok = np.empty(len(senders), dtype=bool)
        senders = np.asarray(senders, dtype=np.int64)
        seqs = np.asarray(seqs, dtype=np.int64)
        refused = kernel.accept_seqs(self.table, senders, seqs, allow_equal, ok)
        if refused < 0:  # a sender the table does not hold yet
            low, top = int(senders.min()), int(senders.max())
            if low < 0 or top >= self.TABLE_IDS:  # not robots' ids: one by one
                pairs = zip(senders.tolist(), seqs.tolist(), strict=True)
                for j, (sender, seq) in enumerate(pairs):
                    ok[j] = self.accept(sender, seq, allow_equal)
                return ok
            refused = kernel.accept_seqs(self._room(top), senders, seqs, allow_equal, ok)
        self.rejected += refused
        return ok

    def accept_distinct(
        self, senders: np.ndarray, seqs: np.ndarray, allow_equal: bool
    ) -> np.ndarray:
        """accept() for each (sender, seq) pair, the senders all different robots' ids (0 ≤ id
        < TABLE_IDS: a round's commands, one per robot), at once in numpy; the mask of those
        accepted."""
        if len(senders) == 0:
            return np.zeros(0, dtype=bool)
        table = self._room(int(senders.max()))
        last = table[senders]
        ok = seqs >= last if allow_equal else seqs > last
        table[senders[ok]] = seqs[ok]
        self.rejected += int(len(ok) - ok.sum())
        return ok

    def seen(self) -> dict[int, int]:
        """The last sequence number accepted from each sender heard."""
        robots = np.flatnonzero(self.table >= 0)
        table = dict(zip(robots.tolist(), self.table[robots].tolist(), strict=True))
        slots = np.flatnonzero(self.services >= 0)
        services = dict(zip((-1 - slots).tolist(), self.services[slots].tolist(), strict=True))
        return {**self.others, **services, **table}


Message = Mocap | Tx | Rx | Cmd | Status | Truth
KINDS: dict[str, type] = {c.__name__.lower(): c for c in (Mocap, Tx, Rx, Cmd, Status, Truth)}


class _DropError(Exception):
    """Internal: why a payload is dropped."""


def _pack_array(a: np.ndarray | None) -> Any:
    if a is None:
        return None
    a = np.ascontiguousarray(a, dtype=_FLOAT)
    return [list(a.shape), a.tobytes()]


def _array(obj: Any, name: str, ndim: int) -> np.ndarray:
    if not (isinstance(obj, list) and len(obj) == 2):
        raise _DropError(f"{name}: not an array")
    shape, data = obj
    if not (isinstance(shape, list) and len(shape) == ndim):
        raise _DropError(f"{name}: expected {ndim} dimensions")
    if not all(isinstance(s, int) and 0 <= s <= MAX_ARRAY_ELEMENTS for s in shape):
        raise _DropError(f"{name}: bad shape {shape!r}")
    count = math.prod(shape)
    if count > MAX_ARRAY_ELEMENTS:
        raise _DropError(f"{name}: {count} elements is too many")
    if not isinstance(data, bytes) or len(data) != count * _FLOAT.itemsize:
        raise _DropError(
            f"{name}: {len(data) if isinstance(data, bytes) else '?'} bytes for {shape}"
        )
    a = np.frombuffer(data, dtype=_FLOAT).reshape(shape)
    if not _all_finite(a):
        raise _DropError(f"{name}: not finite")
    return a


def _all_finite(a: np.ndarray) -> bool:
    """Whether every number of a is finite: for the few numbers of a pose or a command, in
    Python (numpy's isfinite and its reduction cost several times as much on so few)."""
    if a.size <= 16:
        return all(map(math.isfinite, a.ravel().tolist()))
    return bool(np.isfinite(a).all())


_MAX_INT = 2**53


def _int(obj: Any, name: str, lo: int = 0, hi: int = _MAX_INT) -> int:
    if isinstance(obj, bool) or not isinstance(obj, int) or not lo <= obj <= hi:
        raise _DropError(f"{name}: {obj!r} is not an integer in [{lo}, {hi}]")
    return obj


def encode(msg: Message) -> bytes:
    """The bytes of a message: msgpack, or for tx the fixed binary record (below)."""
    if isinstance(msg, Tx):
        return _encode_tx(msg)
    if isinstance(msg, Mocap):
        return _encode_mocap(msg)
    if isinstance(msg, Rx):
        return _encode_rx(msg)
    if isinstance(msg, Cmd):
        return _encode_cmd(msg)
    h = msg.header
    body: dict[str, Any] = {
        "v": SCHEMA,
        "k": type(msg).__name__.lower(),
        "s": int(h.sender),
        "t": int(h.tick),
        "ts": float(h.stamp_s),
        "q": int(h.seq),
    }
    if isinstance(msg, Status):
        body |= {"state": msg.state, "c": {str(k): int(v) for k, v in msg.counters.items()}}
    elif isinstance(msg, Truth):
        body |= {"p": _pack_array(msg.pos), "vel": _pack_array(msg.vel)}
    else:
        raise TypeError(f"not a message: {type(msg).__name__}")
    return msgpack.packb(body, use_bin_type=True)


def _decode(payload: bytes, kind: str, sender: int | None, dim: int | None) -> Message:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise _DropError("payload is not bytes")
    if len(payload) > MAX_MESSAGE_BYTES:
        raise _DropError(f"payload of {len(payload)} bytes is too large")
    if kind == "tx":
        return _decode_tx(bytes(payload), sender, dim)
    if kind == "mocap":
        return _decode_mocap(bytes(payload), sender, dim)
    if kind == "rx":
        return _decode_rx(bytes(payload), sender)
    if kind == "cmd":
        return _decode_cmd(bytes(payload), sender, dim)
    try:
        body = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several types for malformed input
        raise _DropError(f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(body, dict):
        raise _DropError("not a map")
    if body.get("v") != SCHEMA:
        raise _DropError(f"schema {body.get('v')!r}, expected {SCHEMA}")
    if body.get("k") != kind:
        raise _DropError(f"kind {body.get('k')!r}, expected {kind!r}")
    ts = body.get("ts")
    if not isinstance(ts, float) or not math.isfinite(ts):
        raise _DropError("stamp: not a finite float")
    header = Header(
        sender=_int(body.get("s"), "sender", -16),
        tick=_int(body.get("t"), "tick"),
        stamp_s=ts,
        seq=_int(body.get("q"), "seq"),
    )
    if sender is not None and header.sender != sender:
        raise _DropError(f"sender {header.sender} does not match its key ({sender})")

    if kind == "status":
        state, counters = body.get("state"), body.get("c")
        if not isinstance(state, str) or len(state) > 64:
            raise _DropError("state: not a short string")
        if not isinstance(counters, dict) or len(counters) > 64:
            raise _DropError("counters: not a small map")
        return Status(header, state, {str(k): _int(v, f"counter {k}") for k, v in counters.items()})
    if kind == "truth":
        pos, vel = _array(body.get("p"), "pos", 2), _array(body.get("vel"), "vel", 2)
        if pos.shape != vel.shape or (dim is not None and pos.shape[1] != dim):
            raise _DropError(f"truth: shapes {pos.shape} and {vel.shape}")
        return Truth(header, pos, vel)
    raise _DropError(f"unknown kind {kind!r}")


def decode(
    payload: bytes, kind: str, sender: int | None = None, dim: int | None = None
) -> tuple[Message | None, str | None]:
    """(message, None), or (None, why it was dropped). sender: the id its key names, checked
    against the one inside; dim: the expected vector length."""
    try:
        return _decode(payload, kind, sender, dim), None
    except _DropError as bad:
        return None, str(bad)
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        return None, f"malformed ({type(exc).__name__})"


# The tx message is a fixed binary record, not msgpack: an agent decodes up to ~100 of them per
# tick, and a bundle of records of one shape decodes in one numpy call (a msgpack map per peer
# is a Python call tree each). Little-endian: a 48-byte header whose fields are all aligned to their
# size (the compiled check, agent.kernel.tx_records_ok, reads it as six 8-byte words), then
# float64 pos (D), vel (D), blocks (K·F) and group blocks (K·W·(D+1), W = 0 without the group
# relay).
TX_MAGIC = b"ZSTX"
_TX_HEADER = np.dtype(
    [
        ("magic", "S4"),
        ("schema", "<u2"),
        ("reserved", "<u2"),
        ("sender", "<i4"),
        ("group", "<i4"),
        ("tick", "<i8"),
        ("stamp", "<f8"),
        ("seq", "<i8"),
        ("dim", "<u2"),
        ("k", "<u2"),
        ("f", "<u2"),
        ("w", "<u2"),
    ]
)
TX_TICK_OFFSET = _TX_HEADER.fields["tick"][1]
# _TX_HEADER as a struct, to write a record's header in one call.
_TX_HEAD = struct.Struct("<4sHHiiqdqHHHH")
assert _TX_HEAD.size == _TX_HEADER.itemsize


def _first_word(magic: bytes) -> int:
    """A binary record's first 8 bytes as an int64: its magic, the schema, and the two bytes
    after it zero (tx: reserved; rx: its flags), as the compiled checks compare them."""
    return int(np.frombuffer(magic + SCHEMA.to_bytes(2, "little") + bytes(2), "<i8")[0])


_TX_FIRST_WORD = _first_word(TX_MAGIC)
MAX_TX_SENDER = 1 << 20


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
    return head + np.concatenate(parts).astype(_FLOAT, copy=False).tobytes()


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
        ((rows["sender"] < 0) | (rows["sender"] > MAX_TX_SENDER), "bad sender id"),
        ((rows["tick"] < 0) | (rows["seq"] < 0), "negative tick or seq"),
        ((rows["group"] < 0) | (rows["group"] > 1023), "bad group"),
        (~np.isfinite(rows["stamp"]) | ~np.isfinite(rows["x"]).all(axis=1), "not finite"),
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
        raise _DropError("tx: not a tx record")
    head = np.frombuffer(payload, _TX_HEADER, count=1)[0]
    shape = (int(head["dim"]), int(head["k"]), int(head["f"]), int(head["w"]))
    if _tx_floats(*shape) > MAX_ARRAY_ELEMENTS or shape[0] == 0 or shape[1] == 0:
        raise _DropError(f"tx: absurd shape {shape}")
    if dim is not None and shape[0] != dim:
        raise _DropError(f"tx: dimension {shape[0]}, expected {dim}")
    dtype = _tx_dtype(*shape)
    if len(payload) != dtype.itemsize:
        raise _DropError(f"tx: {len(payload)} bytes for a record of {dtype.itemsize}")
    row = np.frombuffer(payload, dtype)
    why = _tx_rows(row, shape)[0]
    if why:
        raise _DropError(why)
    r = row[0]
    if sender is not None and int(r["sender"]) != sender:
        raise _DropError(f"sender {int(r['sender'])} does not match its key ({sender})")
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
    floats = words.view(_FLOAT)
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
# 40-byte header _HEAD. Mocap: then float64 pos (D) and, with flag 1, vel (D). Rx: then the
# byte length of each of its `count` tx payloads (uint32, padded to 8 bytes), then the payloads
# one after another: a bundle of equal records is read by numpy where it lies, without copying.
MOCAP_MAGIC, RX_MAGIC, CMD_MAGIC = b"ZSMC", b"ZSRX", b"ZSCM"
# magic, schema, flags (mocap) or 0 (rx, cmd), sender, D (mocap, cmd) or count (rx), tick,
# stamp, seq. A cmd record: then float64 accel (D).
_HEAD = struct.Struct("<4sHHiIqdq")
# Where the tick lies in each binary record, for a peek that decodes nothing else.
TICK_OFFSETS = {TX_MAGIC: TX_TICK_OFFSET, MOCAP_MAGIC: 16, RX_MAGIC: 16, CMD_MAGIC: 16}
MAX_DIM = 16
_STAMP = struct.Struct("<d")


def record_stamp(payload: bytes) -> float:
    """The stamp of a mocap, rx or cmd record that has been checked (_HEAD: at byte 24)."""
    return _STAMP.unpack_from(payload, 24)[0]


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
        raise _DropError(_NOT_A[magic])
    _, schema, small, who, size, tick, stamp, seq = _HEAD.unpack_from(payload)
    if schema != SCHEMA:
        raise _DropError(f"schema {schema}, expected {SCHEMA}")
    if not math.isfinite(stamp):
        raise _DropError("stamp: not a finite float")
    if who >= -16 and 0 <= tick <= _MAX_INT and 0 <= seq <= _MAX_INT:  # struct gave ints
        header = Header(who, tick, stamp, seq)
    else:  # the field that is out of range, named
        header = Header(_int(who, "sender", -16), _int(tick, "tick"), stamp, _int(seq, "seq"))
    if sender is not None and header.sender != sender:
        raise _DropError(f"sender {header.sender} does not match its key ({sender})")
    return header, small, size


def _encode_mocap(msg: Mocap) -> bytes:
    vel = None if msg.vel is None else np.asarray(msg.vel, dtype=_FLOAT)[None]
    return encode_mocaps(msg.header, np.asarray(msg.pos, dtype=_FLOAT)[None], vel)[0]


@functools.lru_cache(maxsize=8)
def _vector_dtype(dim: int, vectors: int) -> np.dtype:
    """A mocap or cmd record as a numpy record: _HEAD's fields, then `vectors` vectors of D
    numbers (mocap: pos, and vel if flagged; cmd: accel)."""
    head = [("magic", "S4"), ("schema", "<u2"), ("flags", "<u2"), ("sender", "<i4")]
    head += [("dim", "<u4"), ("tick", "<i8"), ("stamp", "<f8"), ("seq", "<i8")]
    return np.dtype([*head, ("x", "<f8", (vectors * dim,))])


def encode_mocaps(header: Header, pos: np.ndarray, vel: np.ndarray | None) -> list[bytes]:
    """The mocap records of M robots at once, pos (M, D) and vel (M, D) or None, the header's
    sequence number counting up from one robot to the next (header.seq for the first): the
    coordinator's every tick, and encode(Mocap(...)) for one."""
    m, dim = pos.shape
    rows = np.zeros(m, _vector_dtype(dim, 1 + (vel is not None)))
    rows["magic"], rows["schema"], rows["flags"] = MOCAP_MAGIC, SCHEMA, int(vel is not None)
    rows["sender"], rows["dim"], rows["tick"] = header.sender, dim, header.tick
    rows["stamp"], rows["seq"] = header.stamp_s, header.seq + np.arange(m)
    rows["x"] = pos if vel is None else np.concatenate([pos, vel], axis=1)
    data, size = rows.tobytes(), rows.dtype.itemsize
    return [data[i * size : (i + 1) * size] for i in range(m)]


def _vector_record(
    payload: bytes, magic: bytes, sender: int | None, dim: int | None, flag_max: int, name: str
) -> tuple[Header, int, int, np.ndarray]:
    """A mocap or cmd record checked: its header, flags, D and its 1 + flags vectors of D
    numbers (name: the first one's, for the reasons)."""
    header, flags, n = _binary_header(payload, magic, sender)
    kind = _KIND[magic]
    if not 0 < n <= MAX_DIM or not 0 <= flags <= flag_max:
        raise _DropError(f"{kind}: dimension {n} or flags {flags} out of range")
    if dim is not None and n != dim:
        raise _DropError(f"{name}: shape ({n},), expected ({dim},)")
    if len(payload) != _HEAD.size + 8 * n * (1 + flags):
        raise _DropError(f"{kind}: {len(payload)} bytes for D={n}")
    values = np.frombuffer(payload, _FLOAT, offset=_HEAD.size)
    if not _all_finite(values):
        raise _DropError(f"{name}: not finite")
    return header, flags, n, values


def _decode_mocap(payload: bytes, sender: int | None, dim: int | None) -> Mocap:
    header, flags, n, values = _vector_record(payload, MOCAP_MAGIC, sender, dim, 1, "pos")
    return Mocap(header, values[:n], values[n:] if flags else None)


def _encode_cmd(msg: Cmd) -> bytes:
    h = msg.header
    return encode_cmd(h.sender, h.tick, h.stamp_s, h.seq, np.asarray(msg.accel, dtype=_FLOAT))


@functools.lru_cache(maxsize=MAX_DIM)
def _cmd_record(dim: int) -> struct.Struct:
    return struct.Struct(f"{_HEAD.format}{dim}d")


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
    caller then decodes them one by one. The sim server's every tick: with 100 robots, one
    decode each cost it 1.7 ms."""
    dtype = _vector_dtype(dim, 1)
    blob = b"".join(payloads)
    if len(blob) != dtype.itemsize * len(payloads):
        return None
    rows = np.frombuffer(blob, dtype)
    limit = _MAX_INT
    ok = (rows["magic"] == CMD_MAGIC) & (rows["schema"] == SCHEMA) & (rows["flags"] == 0)
    ok &= (rows["sender"] == senders) & (rows["dim"] == dim)
    ok &= (rows["tick"] >= 0) & (rows["tick"] <= limit) & (rows["seq"] >= 0)
    ok &= (rows["seq"] <= limit) & np.isfinite(rows["stamp"]) & np.isfinite(rows["x"]).all(axis=1)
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
        raise _DropError(f"peers: {count} is more than {MAX_PEERS}")
    start = _HEAD.size + 4 * (count + count % 2)
    if len(payload) < start:
        raise _DropError(f"rx: {len(payload)} bytes cannot hold {count} lengths")
    lengths = np.frombuffer(payload, "<u4", count=count, offset=_HEAD.size)
    if start + int(lengths.sum(dtype=np.int64)) != len(payload):
        raise _DropError(f"rx: the lengths of its {count} peers do not add up to its size")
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
    except _DropError as bad:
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
    floats = words.view(_FLOAT)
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
