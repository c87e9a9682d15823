"""The Zenoh settings the launcher gives a run's processes (deploy.roles.launched)."""

import os
import threading
import time

import pytest

from agent.transport import ZenohSettings, free_tcp_port, open_session
from deploy.roles import PEER, RX_BATCHES, launched

BUNDLE = bytes(70_000)  # the size of a bundle of 90 peers at N = 100


def _arrived_in_shared_memory(hub: ZenohSettings, agent: ZenohSettings, count: int = 20) -> list:
    """For each of `count` bundle-sized messages from `hub` to `agent`, 20 ms apart: whether
    it arrived in Zenoh's shared memory (its pool is made after the first messages)."""
    got, arrived = [], threading.Semaphore(0)
    with open_session(hub) as hub_session, open_session(agent) as agent_session:

        def on_sample(sample):
            got.append(sample.payload.as_shm() is not None)
            arrived.release()

        sub = agent_session.declare_subscriber("zenswarm/test/rx/0", on_sample)
        pub = hub_session.declare_publisher("zenswarm/test/rx/0")
        for _ in range(200):  # bounded: the subscription takes a moment to reach the hub
            pub.put(BUNDLE)
            if arrived.acquire(timeout=0.1) and len(got) >= count:
                break
            time.sleep(0.02)
        sub.undeclare()
    assert len(got) >= count, f"only {len(got)} of {count} messages arrived"
    return got


def test_a_runs_bundles_do_not_go_through_shared_memory():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    hub, agent = launched("peer", [], [endpoint]), launched("peer", [endpoint], [])
    assert not any(_arrived_in_shared_memory(hub, agent))


@pytest.mark.skipif(
    not os.access("/dev/shm", os.W_OK), reason="no /dev/shm here: Zenoh has no shared memory"
)
def test_zenohs_own_default_would_send_them_through_it():
    """The control of the test above: it can fail (Zenoh turns shared memory on by default)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    hub = ZenohSettings(mode="peer", listen=(endpoint,), extra=PEER)
    agent = ZenohSettings(mode="peer", connect=(endpoint,), extra=PEER)
    assert any(_arrived_in_shared_memory(hub, agent))


def test_bundles_arrive_whole_while_more_are_held_than_the_links_receive_buffers():
    """Each link reuses RX_BATCHES receive buffers. Bundles larger than a batch (fragmented),
    sent back to back while the receiver still holds every sample it got (so no buffer comes
    back to the pool), arrive whole and in order."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    hub, agent = launched("peer", [], [endpoint]), launched("peer", [endpoint], [])
    sent = [bytes([i]) * 70_000 + i.to_bytes(4, "little") for i in range(4 * RX_BATCHES)]
    held, hello, done = [], threading.Event(), threading.Event()
    with open_session(hub) as hub_session, open_session(agent) as agent_session:

        def on_sample(sample):
            if len(sample.payload) == 5:
                hello.set()
            else:
                held.append(sample)  # the sample, and so its buffers, kept
            if len(held) == len(sent):
                done.set()

        sub = agent_session.declare_subscriber("zenswarm/test/rx/0", on_sample)
        pub = hub_session.declare_publisher("zenswarm/test/rx/0")
        for _ in range(100):  # bounded: the subscription takes a moment to reach the hub
            pub.put(b"hello")
            if hello.wait(0.05):
                break
            time.sleep(0.05)
        for payload in sent:
            pub.put(payload)
        done.wait(10.0)
        got = [s.payload.to_bytes() for s in held]
        sub.undeclare()
    assert got == sent
