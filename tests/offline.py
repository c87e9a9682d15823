"""An agent loop without a network: a stand-in for the Zenoh session that hands the caller the
callbacks an agent declared and records what it publishes, in order. For tests that must
drive the callbacks exactly as Zenoh's thread would, and for benchmarks that time an agent's
own work with no transport in it (benchmarks/agent_tick.py)."""

from __future__ import annotations


class OfflineSession:
    """What LockstepAgent asks of a session. `callbacks[topic]` is the callback subscribed to
    that topic ("mocap", "rx"; the key's second to last part); `sent` lists (topic, payload)
    of every put, in order."""

    def __init__(self) -> None:
        self.callbacks: dict[str, object] = {}
        self.sent: list[tuple[str, bytes]] = []

    def declare_subscriber(self, key, handler, **options):
        callback = getattr(handler, "callback", handler)  # a zenoh.handlers.Callback, or not
        self.callbacks[_topic(key)] = callback
        return _Declared()

    def declare_publisher(self, key, **qos):
        return _Publisher(_topic(key), self.sent)

    def liveliness(self):
        return self

    def declare_token(self, key):
        return _Declared()

    def deliver(self, topic: str, payload: bytes) -> None:
        """Hand payload to the callback of `topic`, as Zenoh hands a sample."""
        self.callbacks[topic](Sample(payload))


class Sample:
    """What the agents' callbacks read of a zenoh.Sample: its payload's bytes."""

    def __init__(self, payload: bytes) -> None:
        self.payload = _Payload(payload)


class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Publisher:
    def __init__(self, topic: str, sent: list) -> None:
        self.topic, self.sent = topic, sent

    def put(self, payload) -> None:
        self.sent.append((self.topic, bytes(payload)))  # a bytearray is copied, as Zenoh does


class _Declared:
    def undeclare(self) -> None:
        pass


def _topic(key) -> str:
    """The topic of a key `<prefix>/<topic>/<id>`."""
    return str(key).rsplit("/", 2)[-2]
