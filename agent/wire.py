"""The runtime's messages as they travel: their types, the schema version, the limits a
receiver holds a payload to, and the layouts of the binary records, each declared once.

Every message carries its sender id, tick, send time and sequence number (`Header`). The four
messages of every robot's every tick (mocap, tx, rx, cmd) are fixed little-endian binary records
(agent.records): a header of 8-byte words, laid out by the tables below, then float64 numbers.
The others (status, truth) are msgpack maps (agent.messages). Every struct, numpy dtype, byte
offset and word index of a record, and the range every check holds its fields to, is derived
from RECORD_FIELDS and TX_FIELDS, here. A change of a layout bumps SCHEMA, and a change of a
layout or a range touches agent/kernel.py too: numba's cache of the compiled checks is keyed on
that file, and they compile these tables' word indices and ranges in.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

SCHEMA = 3  # 2: mocap and rx became binary records; 3: cmd too
MAX_MESSAGE_BYTES = 1 << 20  # bigger payloads are dropped unread
MAX_ARRAY_ELEMENTS = 1 << 16
MAX_PEERS = 1024
MAX_DIM = 16
FLOAT = np.dtype("<f8")
# Sender ids of the processes that are not robots.
SIM_SERVER, RADIO, COORDINATOR = -1, -2, -3

MAX_INT = 2**53  # the largest tick or sequence number a receiver takes (a float64 holds it)
MAX_TX_SENDER = 1 << 20  # the largest robot id
MAX_GROUP = 1023  # the largest group id
FINITE = "finite"

# The binary records' headers, (field, numpy type, check) in wire order, every field aligned to
# its size and each header a whole number of 8-byte words, so that the compiled checks
# (agent.kernel) read a record as int64 words: word 0 is magic, schema and flags; the others
# as the comments say. A check is the inclusive range (lo, hi) a receiver holds an integer
# field to, FINITE for a float, or None for the fields each decoder compares with what it
# expects (magic, schema, flags, sizes and shapes). The Python, numpy and compiled checks all
# read their bounds from here (`limits`, `finite`).
RECORD_FIELDS = (  # mocap, rx and cmd: 40 bytes, 5 words
    ("magic", "S4", None),
    ("schema", "<u2", None),
    ("flags", "<u2", None),  # mocap: 1 with velocity; rx and cmd: 0
    ("sender", "<i4", (-16, 2**31 - 1)),  # word 1: sender, then size; < 0: not a robot
    ("size", "<u4", None),  # mocap and cmd: D; rx: how many tx records it carries
    ("tick", "<i8", (0, MAX_INT)),  # word 2
    ("stamp", "<f8", FINITE),  # word 3: the send time [s; sender's monotonic clock]
    ("seq", "<i8", (0, MAX_INT)),  # word 4
)
TX_FIELDS = (  # tx: 48 bytes, 6 words
    ("magic", "S4", None),
    ("schema", "<u2", None),
    ("reserved", "<u2", None),  # 0
    ("sender", "<i4", (0, MAX_TX_SENDER)),  # word 1: sender, then group
    ("group", "<i4", (0, MAX_GROUP)),
    ("tick", "<i8", (0, MAX_INT)),  # word 2; a bundle also holds it to its tick window
    ("stamp", "<f8", FINITE),  # word 3
    ("seq", "<i8", (0, MAX_INT)),  # word 4
    ("dim", "<u2", None),  # word 5, the shape: D, K, F, W (W = 0 without the group relay)
    ("k", "<u2", None),
    ("f", "<u2", None),
    ("w", "<u2", None),
)
MAGIC = {"tx": b"ZSTX", "mocap": b"ZSMC", "rx": b"ZSRX", "cmd": b"ZSCM"}
_STRUCT_CODES = {"S4": "4s", "<u2": "H", "<i4": "i", "<u4": "I", "<i8": "q", "<f8": "d"}


def record_dtype(fields: tuple) -> np.dtype:
    return np.dtype([(name, kind) for name, kind, _ in fields])


def record_struct(fields: tuple, tail: str = "") -> struct.Struct:
    """The header as a struct (then `tail`, struct codes of what follows it)."""
    return struct.Struct("<" + "".join(_STRUCT_CODES[t] for _, t, _ in fields) + tail)


def offsets(fields: tuple) -> dict[str, int]:
    """Each field's byte offset in its record."""
    dtype = record_dtype(fields)
    return {name: dtype.fields[name][1] for name, _, _ in fields}


def limits(fields: tuple) -> dict[str, tuple[int, int]]:
    """The integer fields' ranges (lo, hi), inclusive."""
    return {name: check for name, _, check in fields if isinstance(check, tuple)}


def finite(fields: tuple) -> tuple[str, ...]:
    """The float fields that must be finite."""
    return tuple(name for name, _, check in fields if check == FINITE)


def words(fields: tuple) -> dict[str, int]:
    """The 8-byte word each field lies in."""
    return {name: at // 8 for name, at in offsets(fields).items()}


RECORD_HEADER, TX_HEADER = record_dtype(RECORD_FIELDS), record_dtype(TX_FIELDS)
RECORD_OFFSET, TX_OFFSET = offsets(RECORD_FIELDS), offsets(TX_FIELDS)
RECORD_WORD, TX_WORD = words(RECORD_FIELDS), words(TX_FIELDS)
RECORD_WORDS, TX_WORDS = RECORD_HEADER.itemsize // 8, TX_HEADER.itemsize // 8
RECORD_LIMITS, TX_LIMITS = limits(RECORD_FIELDS), limits(TX_FIELDS)
assert RECORD_HEADER.itemsize % 8 == 0 and TX_HEADER.itemsize % 8 == 0
# Where the tick lies in each binary record, for a peek that decodes nothing else.
TICK_OFFSETS = {
    magic: (TX_OFFSET if kind == "tx" else RECORD_OFFSET)["tick"] for kind, magic in MAGIC.items()
}


class Header(NamedTuple):
    """What every message carries. A named tuple, not a frozen dataclass: an agent makes four
    a tick, and a frozen dataclass is several times dearer to make."""

    sender: int  # robot id, or SIM_SERVER / RADIO / COORDINATOR
    tick: int  # control step the content belongs to
    stamp_s: float  # send time [s; sender's monotonic clock]
    seq: int  # per-sender sequence number, strictly increasing


@dataclass(frozen=True)
class Mocap:
    """A robot's pose from motion capture: position [m], velocity [m/s] when measured, and
    for robots that face a direction its heading, a unit vector in the world frame (2D:
    (cos θ, sin θ))."""

    header: Header
    pos: np.ndarray  # (D,)
    vel: np.ndarray | None  # (D,) or None
    heading: np.ndarray | None = None  # (D,) unit vector, or None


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
    """The simulator's ground truth at a tick: every robot's position and velocity, and the
    heading of robots that face a direction [rad] (the model's `heading`)."""

    header: Header
    pos: np.ndarray  # (N, D)
    vel: np.ndarray  # (N, D)
    heading: np.ndarray | None = None  # (N,) or None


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


Message = Mocap | Tx | Rx | Cmd | Status | Truth
KINDS: dict[str, type] = {c.__name__.lower(): c for c in (Mocap, Tx, Rx, Cmd, Status, Truth)}


class DropError(Exception):
    """Why a payload is dropped (the decoders' own: `decode` returns it as the reason)."""


def all_finite(a: np.ndarray) -> bool:
    """Whether every number of a is finite: for the few numbers of a pose or a command, in
    Python (numpy's isfinite and its reduction cost several times as much on so few)."""
    if a.size <= 16:
        return all(map(math.isfinite, a.ravel().tolist()))
    return bool(np.isfinite(a).all())


def checked_int(obj: Any, name: str, lo: int = 0, hi: int = MAX_INT) -> int:
    if isinstance(obj, bool) or not isinstance(obj, int) or not lo <= obj <= hi:
        raise DropError(f"{name}: {obj!r} is not an integer in [{lo}, {hi}]")
    return obj
