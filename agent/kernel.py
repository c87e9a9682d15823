"""One agent's control step compiled: features, relays, group relay and forward pass in one call.

`AgentCore.step` in numpy spends most of its time in numpy's machinery, not in arithmetic: some
forty small array operations per tick, which cost several times more in a process that wakes with
cold caches (benchmarks/cold_wake.py). This module does the same arithmetic in one compiled function
(numba), whose code and data fit in a few cache lines. `agent.features` stays the reference: a test
proves both give the same blocks and commands.

The function has one signature and is compiled when this module is first imported (about 4 s),
then loaded from numba's cache on disk (__pycache__); agent processes forked from the fork
server share the compiled code. The same holds for the other functions here: the checks of a
batch of tx records (`tx_records_ok`) and of a whole rx bundle, its header and lengths as well
(`rx_bundle_ok`: an agent reads each tick's bundle with one call), the replay check of a
bundle's peers (`accept_seqs`), the Kalman filter's period (`kalman_step`, for
agent.estimation), and a lockstep round's two messages each in one call (`pose_tx`: a pose
to the tx; `bundle_cmd`: a bundle to the command, with `step`; for agent.lane).
"""

from __future__ import annotations

import numpy as np
from numba import njit, types

from agent.wire import RECORD_LIMITS, RECORD_WORD, RECORD_WORDS, TX_LIMITS, TX_WORD, TX_WORDS

# The binary records' words (agent.wire's layout tables), as the compiled checks index them.
# Module constants: numba compiles them into the code.
_W_SENDER = RECORD_WORD["sender"]  # sender (low half), then size (high half)
_W_TICK, _W_STAMP, _W_SEQ = RECORD_WORD["tick"], RECORD_WORD["stamp"], RECORD_WORD["seq"]
_HEAD_WORDS = RECORD_WORDS  # mocap, rx and cmd: then their numbers, or rx's lengths
_TX_SENDER = TX_WORD["sender"]  # sender (low half), then group (high half)
_TX_TICK, _TX_STAMP, _TX_SEQ = TX_WORD["tick"], TX_WORD["stamp"], TX_WORD["seq"]
_TX_SHAPE = TX_WORD["dim"]  # D, K, F, W as four uint16
_TX_WORDS = TX_WORDS  # then pos, vel, blocks and group blocks
assert (_W_SENDER, _W_TICK, _W_STAMP, _W_SEQ) == (_TX_SENDER, _TX_TICK, _TX_STAMP, _TX_SEQ)
# The ranges the checks hold the integer fields to (agent.wire's tables).
_TX_SENDER_LO, _TX_SENDER_HI = TX_LIMITS["sender"]
_TX_GROUP_LO, _TX_GROUP_HI = TX_LIMITS["group"]
_TX_TICK_LO, _TX_TICK_HI = TX_LIMITS["tick"]
_TX_SEQ_LO, _TX_SEQ_HI = TX_LIMITS["seq"]
_TICK_LO, _TICK_HI = RECORD_LIMITS["tick"]
_SEQ_LO, _SEQ_HI = RECORD_LIMITS["seq"]


def compiled(dispatcher):
    """The compiled function of one of this module's functions (each has one signature),
    called without numba's dispatch: the dispatcher works out the type of every argument on
    every call, a sizeable part of a cold agent's tick for pose_tx's 11 and bundle_cmd's 27
    arguments (`benchmarks.agent_tick`, its `dispatch` rows). Without it an array of the wrong
    dtype is still refused (TypeError), but one of the wrong number of dimensions is read as if
    it had the right one, and a float given for an int is cut to it: a caller passes only
    arguments whose types it fixed once (agent.lane: its own buffers, Python ints and floats, a
    payload's bytes)."""
    (signature,) = dispatcher.signatures
    return dispatcher.overloads[signature].entry_point


# One signature, compiled at import (from numba's cache after the first time). The inputs are
# read-only arrays of any layout, so the views of a decoded bundle (read-only: they are a
# received buffer's) and the contiguous arrays of tests both fit it; the outputs are writable.
def _in(ndim: int, dtype=types.float64):
    return types.Array(dtype, ndim, "A", readonly=True)


def _out(ndim: int, dtype=types.float64):
    return types.Array(dtype, ndim, "A")


_SIGNATURE = types.void(
    types.int64,  # robot_id
    types.int64,  # group
    _in(1),  # pos
    _in(1),  # vel
    _in(1, types.int64),  # ids
    _in(1, types.int64),  # groups
    _in(2),  # peer_pos
    _in(2),  # peer_vel
    _in(3),  # peer_blocks
    _in(4),  # peer_group_blocks
    types.float64,  # d_same
    types.float64,  # d_diff
    types.float64,  # radius
    _in(1),  # goal
    types.boolean,  # mean
    _out(2),  # blocks
    _out(3),  # group_blocks
    _in(2),  # w_in
    _in(1),  # b1
    _in(2),  # w2_t
    _in(1),  # b2
    types.float64,  # a_max
    _out(1),  # u
)


@njit(_SIGNATURE, cache=True, nogil=True)
def step(
    robot_id,
    group,
    pos,
    vel,
    ids,
    groups,
    peer_pos,
    peer_vel,
    peer_blocks,
    peer_group_blocks,
    d_same,
    d_diff,
    radius,
    goal,
    mean,
    blocks,
    group_blocks,
    w_in,
    b1,
    w2_t,
    b2,
    a_max,
    u,
):
    """One tick of agent.core.AgentCore.step (see there for the meaning), in place.

    ids, groups (M,); peer_pos, peer_vel (M, D); peer_blocks (M, K, F); peer_group_blocks
    (M, K, W, D+1), W = 0 without the group relay; goal (D,) r_g, or (0,) for none; mean: the
    exchange mode is "mean". Writes z(t) into blocks (K+1, F), G(t) into group_blocks
    (K+1, W, D+1) and the command into u (D,)."""
    m, dim = peer_pos.shape
    k = peer_blocks.shape[1]
    f = blocks.shape[1]
    w = group_blocks.shape[1]
    r2 = radius * radius
    x = np.zeros(f)
    near = np.zeros(m, np.bool_)
    count = 0
    for j in range(m):
        if ids[j] == robot_id:
            continue
        dist2 = 0.0
        for c in range(dim):
            diff = pos[c] - peer_pos[j, c]
            dist2 += diff * diff
        if dist2 <= 0.0 or dist2 >= r2:
            continue
        near[j] = True
        count += 1
        inv_r = 1.0 / np.sqrt(dist2)
        inv_r2 = inv_r * inv_r
        d = d_same if groups[j] == group else d_diff
        d_r = d * inv_r
        d_r3 = d_r * inv_r2
        for c in range(dim):
            rel = pos[c] - peer_pos[j, c]
            x[c] += vel[c] - peer_vel[j, c]  # f1
            x[dim + c] += rel  # f2
            x[2 * dim + c] += d_r3 * rel  # f3
            x[3 * dim + c] += inv_r2 * rel  # f4
            x[4 * dim + c] += d_r * rel  # f5
    for c in range(dim):
        x[5 * dim + c] = vel[c]  # f6
    if goal.shape[0] == dim:  # f7: the goal offset, when the goal is within R
        seen2 = 0.0
        for c in range(dim):
            seen2 += (goal[c] - pos[c]) ** 2
        if np.sqrt(seen2) <= radius:
            for c in range(dim):
                x[6 * dim + c] = goal[c] - pos[c]
    # z(t): x and the sum (or mean) of the neighbours' blocks of t − 1.
    scale = 1.0 / max(1, count) if mean else 1.0
    blocks[0, :] = x
    for b in range(k):
        for i in range(f):
            total = 0.0
            for j in range(m):
                if near[j]:
                    total += peer_blocks[j, b, i]
            blocks[b + 1, i] = total * scale
    # G(t): own [r, 1] in its group's channel, and the neighbours' mean of G(t − 1).
    width = dim + 1
    if w:
        group_blocks[0, :, :] = 0.0
        group_blocks[0, group, :dim] = pos
        group_blocks[0, group, dim] = 1.0
        g_scale = 1.0 / max(1, count)
        for b in range(k):
            for g in range(w):
                for c in range(width):
                    total = 0.0
                    for j in range(m):
                        if near[j]:
                            total += peer_group_blocks[j, b, g, c]
                    group_blocks[b + 1, g, c] = total * g_scale
    # The policy's inputs: the blocks, then per hop own and others' w·(c − r_i) and w.
    n_in = w_in.shape[0]
    z = np.empty(n_in)
    z[: (k + 1) * f] = blocks.ravel()
    if w:
        at = (k + 1) * f
        for b in range(k):
            relayed = group_blocks[b + 1]
            w_own = relayed[group, dim]
            w_others = -w_own
            for g in range(w):
                w_others += relayed[g, dim]
            for c in range(dim):
                others = -relayed[group, c]
                for g in range(w):
                    others += relayed[g, c]
                z[at + c] = relayed[group, c] - w_own * pos[c]
                z[at + width + c] = others - w_others * pos[c]
            z[at + dim] = w_own
            z[at + width + dim] = w_others
            at += 2 * width
    # Forward pass: u = clip(W2·tanh(W1·z + b1) + b2 + L·z, ±a_max), scale folded into w_in.
    hidden = b1.shape[0]
    y = np.zeros(w_in.shape[1])
    for c in range(n_in):
        zc = z[c]
        if zc != 0.0:
            for i in range(w_in.shape[1]):
                y[i] += zc * w_in[c, i]
    for c in range(dim):
        u[c] = b2[c] + y[hidden + c]
    for i in range(hidden):
        h = np.tanh(y[i] + b1[i])
        for c in range(dim):
            u[c] += h * w2_t[i, c]
    for c in range(dim):
        u[c] = min(a_max, max(-a_max, u[c]))


_WORDS = types.Array(types.int64, 1, "C", readonly=True)
_FLOATS = types.Array(types.float64, 1, "C", readonly=True)
_I64 = types.int64
_F64 = types.float64


@njit(
    types.boolean(_WORDS, _FLOATS, _I64, _I64, _I64, _I64, _I64, _I64, _I64, _out(2, _I64)),
    cache=True,
    nogil=True,
)
def tx_records_ok(words, floats, base, m, width, first_word, shape_word, tick, oldest, ints):
    """Whether every tx record passes every check of agent.messages (magic, schema, shapes,
    sender, group, tick window, seq, finite numbers, no sender twice); on the way, the senders,
    groups and sequence numbers into ints (3, M). The M records of `width` 8-byte words each
    start at word `base` of words and floats, two views of the same bytes: the 48-byte header
    is _TX_WORDS 8-byte words (agent.wire)."""
    for r in range(m):
        at = base + r * width
        if words[at] != first_word or words[at + _TX_SHAPE] != shape_word:
            return False
        sender = np.int64(np.int32(words[at + _TX_SENDER] & 0xFFFFFFFF))  # the low half
        group = words[at + _TX_SENDER] >> 32
        t, seq = words[at + _TX_TICK], words[at + _TX_SEQ]
        if not (_TX_SENDER_LO <= sender <= _TX_SENDER_HI and _TX_GROUP_LO <= group <= _TX_GROUP_HI):
            return False
        if not (_TX_SEQ_LO <= seq <= _TX_SEQ_HI and _TX_TICK_LO <= t <= _TX_TICK_HI):
            return False
        if t < oldest or t > tick:
            return False
        if not np.isfinite(floats[at + _TX_STAMP]):
            return False
        for c in range(at + _TX_WORDS, at + width):  # pos, vel and blocks
            if not np.isfinite(floats[c]):
                return False
        for q in range(r):
            if ints[0, q] == sender:
                return False
        ints[0, r], ints[1, r], ints[2, r] = sender, group, seq
    return True


@njit(
    types.boolean(_WORDS, _FLOATS, _I64, _I64, _I64, _I64, _I64, _I64, _I64, _out(2, _I64)),
    cache=True,
    nogil=True,
)
def rx_bundle_ok(
    words, floats, first_word, sender, width, tx_first_word, shape_word, tick, oldest, ints
):
    """Whether an rx bundle, read as 8-byte words, is one that agent.messages would take
    whole: its header (first word: magic, schema, flags 0; then `sender`, the count
    M = ints.shape[1] > 0, a tick and seq in [0, 2^53], a finite stamp), M lengths of `width`
    words each adding up to the bundle's size, and M tx records that pass tx_records_ok
    (whose ints it fills). False sends the caller to the checks that say what is wrong."""
    m = ints.shape[1]
    if words.shape[0] < _HEAD_WORDS or words[0] != first_word:
        return False
    who = words[_W_SENDER] & 0xFFFFFFFF
    if who >= 1 << 31:
        who -= 1 << 32
    if who != sender or (words[_W_SENDER] >> 32) & 0xFFFFFFFF != m or m == 0:
        return False
    tick_ok = _TICK_LO <= words[_W_TICK] <= _TICK_HI
    seq_ok = _SEQ_LO <= words[_W_SEQ] <= _SEQ_HI
    if not (tick_ok and seq_ok and np.isfinite(floats[_W_STAMP])):
        return False
    base = _HEAD_WORDS + (m + m % 2) // 2  # the header, then M uint32 lengths padded to 8 bytes
    if words.shape[0] != base + m * width:
        return False
    for j in range(m):
        if (words[_HEAD_WORDS + j // 2] >> (32 * (j % 2))) & 0xFFFFFFFF != 8 * width:
            return False
    return tx_records_ok(
        words, floats, base, m, width, tx_first_word, shape_word, tick, oldest, ints
    )


@njit(
    _I64(_out(1, _I64), _in(1, _I64), _in(1, _I64), types.boolean, _out(1, types.boolean)),
    cache=True,
    nogil=True,
)
def accept_seqs(last, senders, seqs, allow_equal, ok):
    """agent.messages.SeqGuard.accept for each (sender, seq) pair in turn: last[sender] is the
    last sequence number accepted from that robot (−1: none yet), ok[j] whether pair j was.
    Returns how many were refused, or −1 (and changes nothing) if a sender is not in `last`."""
    for j in range(senders.shape[0]):
        if not 0 <= senders[j] < last.shape[0]:
            return -1
    refused = 0
    for j in range(senders.shape[0]):
        sender, seq = senders[j], seqs[j]
        prev = last[sender]
        if seq > prev or (allow_equal and seq == prev):
            last[sender] = seq
            ok[j] = True
        else:
            ok[j] = False
            refused += 1
    return refused


@njit(inline="always")
def _mm(a, b, transpose_b=False):
    """a @ b (or a @ bᵀ) in loops: numba's `@` would call BLAS through scipy, which the agent
    processes do not load."""
    rows, inner = a.shape
    cols = b.shape[0] if transpose_b else b.shape[1]
    out = np.zeros((rows, cols))
    for i in range(rows):
        for j in range(cols):
            acc = 0.0
            for k in range(inner):
                acc += a[i, k] * (b[j, k] if transpose_b else b[k, j])
            out[i, j] = acc
    return out


@njit(inline="always")
def _mv(a, v):
    out = np.zeros(a.shape[0])
    for i in range(a.shape[0]):
        acc = 0.0
        for k in range(a.shape[1]):
            acc += a[i, k] * v[k]
        out[i] = acc
    return out


@njit(
    types.void(_out(1), _out(2), _in(2), _in(2), _in(2), _in(2), _in(1), types.boolean),
    cache=True,
    nogil=True,
)
def kalman_step(x, p, f, q, h, r, z, measured):
    """One period of a linear Kalman filter, in place on the state x (n,) and covariance p
    (n, n): filterpy's `KalmanFilter.predict` (x = F x, P = F P Fᵀ + Q), then, if measured,
    its `update` with the position z (m,) (y = z − H x, S = H P Hᵀ + R, K = P Hᵀ S⁻¹,
    x += K y, P = (I − K H) P (I − K H)ᵀ + K R Kᵀ, the Joseph form filterpy uses). What
    agent.estimation runs instead of filterpy's numpy calls, some fifteen small array
    operations that a process waking with cold caches pays dearly for; a test proves both give
    the same estimates."""
    n, m = x.shape[0], z.shape[0]
    fx = _mv(f, x)
    pp = _mm(_mm(f, p), f, True) + q
    if not measured:
        x[:] = fx
        p[:, :] = pp
        return
    y = z - _mv(h, fx)
    pht = _mm(pp, h, True)
    s = _mm(h, pht) + r
    # S⁻¹ by Gauss-Jordan elimination with partial pivoting: S is m × m, m ≤ 3.
    si = np.eye(m)
    for c in range(m):
        piv = c
        for k in range(c + 1, m):
            if abs(s[k, c]) > abs(s[piv, c]):
                piv = k
        for j in range(m):
            s[c, j], s[piv, j] = s[piv, j], s[c, j]
            si[c, j], si[piv, j] = si[piv, j], si[c, j]
        d = s[c, c]
        for j in range(m):
            s[c, j] /= d
            si[c, j] /= d
        for k in range(m):
            if k != c:
                g = s[k, c]
                for j in range(m):
                    s[k, j] -= g * s[c, j]
                    si[k, j] -= g * si[c, j]
    gain = _mm(pht, si)
    ky = _mv(gain, y)
    for i in range(n):
        x[i] = fx[i] + ky[i]
    i_kh = np.eye(n) - _mm(gain, h)
    p[:, :] = _mm(_mm(i_kh, pp), i_kh, True) + _mm(_mm(gain, r), gain, True)


# A payload as numba takes it straight from Python: the bytes Zenoh hands a callback (no numpy
# array to make first), and the bytearray an agent writes its next message into.
_BYTES = types.Bytes(types.uint8, 1, "C", readonly=True)
_BYTEARRAY = types.ByteArray(types.uint8, 1, "C")


@njit(
    types.boolean(
        _BYTES, _I64, _I64, _I64, _out(1, _I64), _out(1), _in(2), _in(3), _BYTEARRAY, _F64, _I64
    ),
    cache=True,
    nogil=True,
)
def pose_tx(pose, first_word, who_dim, tick, services, state, blocks, group_blocks, tx, stamp, seq):
    """A lockstep agent's pose to its tx in one call (agent.lane): whether `pose` is a mocap
    record that agent.messages would take as this round's, measured velocity and all: first
    word first_word (magic, schema, the velocity flag), sender and dimension who_dim (the
    second word), tick `tick`, a finite stamp, a sequence number above the last one accepted
    from its sender (services[−sender − 1], SeqGuard's) and at most 2^53, finite numbers. If it
    is: its sequence number accepted, position and velocity into state (2D,), and the tx record
    of the tick into tx: stamp, seq, state, blocks[:-1] and group_blocks[:-1] (the caller wrote
    its constant words (magic, sender, shape) once). False: not such a record, nothing changed (the
    caller's decode then says why)."""
    d = state.shape[0] // 2
    if len(pose) != 8 * (_HEAD_WORDS + 2 * d):
        return False
    words = np.frombuffer(pose, np.int64)
    floats = words.view(np.float64)
    if words[0] != first_word or words[_W_SENDER] != who_dim or words[_W_TICK] != tick:
        return False
    who = np.int64(np.int32(words[_W_SENDER] & 0xFFFFFFFF))
    slot = -who - 1
    if not 0 <= slot < services.shape[0]:
        return False
    if not (services[slot] < words[_W_SEQ] <= _SEQ_HI) or not np.isfinite(floats[_W_STAMP]):
        return False
    for c in range(2 * d):
        if not np.isfinite(floats[_HEAD_WORDS + c]):
            return False
    services[slot] = words[_W_SEQ]
    out = np.frombuffer(tx, np.int64)
    out_f = out.view(np.float64)
    out[_TX_TICK], out_f[_TX_STAMP], out[_TX_SEQ] = tick, stamp, seq
    for c in range(2 * d):
        state[c] = floats[_HEAD_WORDS + c]
        out_f[_TX_WORDS + c] = floats[_HEAD_WORDS + c]
    at = _TX_WORDS + 2 * d
    for b in range(blocks.shape[0] - 1):
        for i in range(blocks.shape[1]):
            out_f[at] = blocks[b, i]
            at += 1
    for b in range(group_blocks.shape[0] - 1):
        for g in range(group_blocks.shape[1]):
            for c in range(group_blocks.shape[2]):
                out_f[at] = group_blocks[b, g, c]
                at += 1
    return True


@njit(
    types.boolean(
        _BYTES,
        _in(1, _I64),
        _I64,
        _I64,
        _out(1, _I64),
        _out(1, _I64),
        _I64,
        _I64,
        _in(1),
        _in(1),
        _F64,
        _F64,
        _F64,
        _in(1),
        types.boolean,
        _out(2),
        _out(3),
        _in(2),
        _in(1),
        _in(2),
        _in(1),
        _F64,
        _out(1),
        _BYTEARRAY,
        _F64,
        _I64,
    ),
    cache=True,
    nogil=True,
)
def bundle_cmd(
    bundle,
    layout,
    tick,
    oldest,
    services,
    table,
    robot_id,
    group,
    pos,
    vel,
    d_same,
    d_diff,
    radius,
    goal,
    mean,
    blocks,
    group_blocks,
    w_in,
    b1,
    w2_t,
    b2,
    a_max,
    u,
    cmd,
    stamp,
    seq,
):
    """A lockstep agent's bundle to its command in one call (agent.lane): whether `bundle` is
    the rx record of `tick` that agent.messages would take whole (rx_bundle_ok, with the tx of
    ticks oldest..tick and at most layout[5] of them), its sequence number above the radio's
    last (services[-layout[1] - 1]) and no peer's below the last one accepted from that robot
    (table, SeqGuard's: the same message forwarded again passes). If it is: every sequence
    number accepted, the step of `step` from the pose (pos, vel) and the peers, in place on
    blocks and group_blocks, and the command into u and into the cmd record `cmd` (stamp,
    seq; the caller wrote its constant words once). False: nothing changed (the caller's
    decode then says why). layout: the rx record's first word, the radio's id, the tx
    record's first word, its shape word and width in words, the most peers of a bundle."""
    if len(bundle) % 8 or len(bundle) < 8 * _HEAD_WORDS:
        return False
    words = np.frombuffer(bundle, np.int64)
    floats = words.view(np.float64)
    m = (words[_W_SENDER] >> 32) & 0xFFFFFFFF
    if not 0 < m <= layout[5] or words[_W_TICK] != tick:
        return False
    width = layout[4]
    ints = np.empty((3, m), np.int64)  # sender, group, seq
    if not rx_bundle_ok(
        words, floats, layout[0], layout[1], width, layout[2], layout[3], tick, oldest, ints
    ):
        return False
    slot = -layout[1] - 1
    if not 0 <= slot < services.shape[0] or words[_W_SEQ] <= services[slot]:
        return False
    for j in range(m):
        sender = ints[0, j]
        if sender >= table.shape[0] or ints[2, j] < table[sender]:
            return False
    services[slot] = words[_W_SEQ]
    for j in range(m):
        table[ints[0, j]] = ints[2, j]
    d, k, f = pos.shape[0], blocks.shape[0] - 1, blocks.shape[1]
    w = group_blocks.shape[1]
    base = _HEAD_WORDS + (m + m % 2) // 2
    rows = floats[base : base + m * width].reshape((m, width))
    x = rows[:, _TX_WORDS:]
    # The peers' blocks as views of their records where they lie (copied, with 90 peers they
    # were 56 kB more to write and read each tick, in a process waking with cold caches).
    row, item = x.strides
    peer_blocks = np.lib.stride_tricks.as_strided(
        x[:, 2 * d :], shape=(m, k, f), strides=(row, f * item, item)
    )
    peer_groups = np.lib.stride_tricks.as_strided(
        x[:, 2 * d + k * f :],
        shape=(m, k, w, d + 1),
        strides=(row, w * (d + 1) * item, (d + 1) * item, item),
    )
    step(
        robot_id,
        group,
        pos,
        vel,
        ints[0],
        ints[1],
        x[:, :d],
        x[:, d : 2 * d],
        peer_blocks,
        peer_groups,
        d_same,
        d_diff,
        radius,
        goal,
        mean,
        blocks,
        group_blocks,
        w_in,
        b1,
        w2_t,
        b2,
        a_max,
        u,
    )
    out = np.frombuffer(cmd, np.int64)
    out_f = out.view(np.float64)
    out[_W_TICK], out_f[_W_STAMP], out[_W_SEQ] = tick, stamp, seq
    for c in range(d):
        out_f[_HEAD_WORDS + c] = u[c]
    return True
