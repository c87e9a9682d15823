"""Message authentication (HMAC-SHA256 with a swarm key) and replay protection (sequence
numbers that must grow), for every kind of message alike."""

from __future__ import annotations

import hmac
import time

import numpy as np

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
