"""Wire messages of the runtime (ARCHITECTURE.md, "Messages"), with a schema version: the one
module to import for them.

Every message carries its kind, schema version, sender id, tick, send time and sequence number.
The four messages of every robot's every tick (mocap, tx, rx, cmd) are fixed binary records
(agent.records, laid out by agent.wire); the others (status, truth) are msgpack maps, here.
`decode` never raises: it returns the message, or None and the reason it was dropped, so a loop
can count drops and carry on. Arrays travel as little-endian float64 bytes with their shape.
"""

from __future__ import annotations

import math
from typing import Any

import msgpack
import numpy as np

from agent.records import (
    CMD_MAGIC,
    MOCAP_MAGIC,
    RX_MAGIC,
    TX_MAGIC,
    LaneRecords,
    _decode_cmd,
    _decode_mocap,
    _decode_rx,
    _decode_tx,
    _encode_cmd,
    _encode_mocap,
    _encode_rx,
    _encode_tx,
    decode_cmd_batch,
    decode_rx_batch,
    decode_tx_batch,
    encode_cmd,
    encode_mocaps,
    encode_rx,
    lane_records,
    record_stamp,
)
from agent.signing import TAG_BYTES, SeqGuard, Signer, first_seq, open_sealed, seal
from agent.wire import (
    COORDINATOR,
    FLOAT,
    KINDS,
    MAX_ARRAY_ELEMENTS,
    MAX_MESSAGE_BYTES,
    MAX_PEERS,
    RADIO,
    SCHEMA,
    SIM_SERVER,
    TICK_OFFSETS,
    Cmd,
    DropError,
    Header,
    Message,
    Mocap,
    Rx,
    Status,
    Truth,
    Tx,
    TxBatch,
    all_finite,
    checked_int,
)

__all__ = [
    "CMD_MAGIC",
    "COORDINATOR",
    "KINDS",
    "MAX_MESSAGE_BYTES",
    "MAX_PEERS",
    "MOCAP_MAGIC",
    "RADIO",
    "RX_MAGIC",
    "SCHEMA",
    "SIM_SERVER",
    "TAG_BYTES",
    "TICK_OFFSETS",
    "TX_MAGIC",
    "Cmd",
    "Header",
    "LaneRecords",
    "Message",
    "Mocap",
    "Rx",
    "SeqGuard",
    "Signer",
    "Status",
    "Truth",
    "Tx",
    "TxBatch",
    "decode",
    "decode_cmd_batch",
    "decode_rx_batch",
    "decode_tx_batch",
    "encode",
    "encode_cmd",
    "encode_mocaps",
    "encode_rx",
    "first_seq",
    "lane_records",
    "open_sealed",
    "record_stamp",
    "seal",
]


def _pack_array(a: np.ndarray | None) -> Any:
    if a is None:
        return None
    a = np.ascontiguousarray(a, dtype=FLOAT)
    return [list(a.shape), a.tobytes()]


def _array(obj: Any, name: str, ndim: int) -> np.ndarray:
    if not (isinstance(obj, list) and len(obj) == 2):
        raise DropError(f"{name}: not an array")
    shape, data = obj
    if not (isinstance(shape, list) and len(shape) == ndim):
        raise DropError(f"{name}: expected {ndim} dimensions")
    if not all(isinstance(s, int) and 0 <= s <= MAX_ARRAY_ELEMENTS for s in shape):
        raise DropError(f"{name}: bad shape {shape!r}")
    count = math.prod(shape)
    if count > MAX_ARRAY_ELEMENTS:
        raise DropError(f"{name}: {count} elements is too many")
    if not isinstance(data, bytes) or len(data) != count * FLOAT.itemsize:
        raise DropError(
            f"{name}: {len(data) if isinstance(data, bytes) else '?'} bytes for {shape}"
        )
    a = np.frombuffer(data, dtype=FLOAT).reshape(shape)
    if not all_finite(a):
        raise DropError(f"{name}: not finite")
    return a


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
        if msg.heading is not None:
            body["h"] = _pack_array(msg.heading)
    else:
        raise TypeError(f"not a message: {type(msg).__name__}")
    return msgpack.packb(body, use_bin_type=True)


def _decode(payload: bytes, kind: str, sender: int | None, dim: int | None) -> Message:
    if not isinstance(payload, bytes | bytearray | memoryview):
        raise DropError("payload is not bytes")
    if len(payload) > MAX_MESSAGE_BYTES:
        raise DropError(f"payload of {len(payload)} bytes is too large")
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
        raise DropError(f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(body, dict):
        raise DropError("not a map")
    if body.get("v") != SCHEMA:
        raise DropError(f"schema {body.get('v')!r}, expected {SCHEMA}")
    if body.get("k") != kind:
        raise DropError(f"kind {body.get('k')!r}, expected {kind!r}")
    ts = body.get("ts")
    if not isinstance(ts, float) or not math.isfinite(ts):
        raise DropError("stamp: not a finite float")
    header = Header(
        sender=checked_int(body.get("s"), "sender", -16),
        tick=checked_int(body.get("t"), "tick"),
        stamp_s=ts,
        seq=checked_int(body.get("q"), "seq"),
    )
    if sender is not None and header.sender != sender:
        raise DropError(f"sender {header.sender} does not match its key ({sender})")

    if kind == "status":
        state, counters = body.get("state"), body.get("c")
        if not isinstance(state, str) or len(state) > 64:
            raise DropError("state: not a short string")
        if not isinstance(counters, dict) or len(counters) > 64:
            raise DropError("counters: not a small map")
        counts = {str(k): checked_int(v, f"counter {k}") for k, v in counters.items()}
        return Status(header, state, counts)
    if kind == "truth":
        pos, vel = _array(body.get("p"), "pos", 2), _array(body.get("vel"), "vel", 2)
        if pos.shape != vel.shape or (dim is not None and pos.shape[1] != dim):
            raise DropError(f"truth: shapes {pos.shape} and {vel.shape}")
        heading = None
        if "h" in body:
            heading = _array(body["h"], "heading", 1)
            if heading.shape != (pos.shape[0],):
                raise DropError(f"truth: heading of shape {heading.shape}")
        return Truth(header, pos, vel, heading)
    raise DropError(f"unknown kind {kind!r}")


def decode(
    payload: bytes, kind: str, sender: int | None = None, dim: int | None = None
) -> tuple[Message | None, str | None]:
    """(message, None), or (None, why it was dropped). sender: the id its key names, checked
    against the one inside; dim: the expected vector length."""
    try:
        return _decode(payload, kind, sender, dim), None
    except DropError as bad:
        return None, str(bad)
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:
        return None, f"malformed ({type(exc).__name__})"
