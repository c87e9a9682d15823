"""Zenoh on loopback: a router and two clients exchange a message; bad settings are refused."""

import threading

import pytest

from agent.errors import ConfigError
from agent.transport import ZenohSettings, free_tcp_port, open_session


def test_router_and_clients_exchange_messages_on_loopback():
    port = free_tcp_port()
    got, arrived = [], threading.Event()
    with (  # opened left to right: the router first
        open_session(ZenohSettings.loopback_router(port)),
        open_session(ZenohSettings.loopback_client(port)) as rx_session,
        open_session(ZenohSettings.loopback_client(port)) as tx_session,
    ):

        def on_sample(sample):  # stores only: no work on Zenoh's threads
            got.append(bytes(sample.payload.to_bytes()))
            arrived.set()

        sub = rx_session.declare_subscriber("zenswarm/test/ping", on_sample)
        pub = tx_session.declare_publisher("zenswarm/test/ping")
        for _ in range(50):  # the subscription takes a moment to reach the router
            pub.put(b"hello")
            if arrived.wait(0.1):
                break
        sub.undeclare()
    assert got and got[0] == b"hello"


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"mode": "mesh"}, "mode"),
        ({"connect": ("127.0.0.1:7447",)}, "endpoint"),
        ({"config_file": "/nonexistent.json5"}, "no such file"),
    ],
)
def test_bad_settings_are_refused(kwargs, needle):
    with pytest.raises(ConfigError, match=needle):
        ZenohSettings(**kwargs)


def test_a_client_with_no_router_gets_one_line_naming_the_endpoint():
    port = free_tcp_port()  # nothing listens on it
    with pytest.raises(ConfigError) as err:
        open_session(ZenohSettings.loopback_client(port))
    text = str(err.value)
    assert text.startswith("zenoh: cannot open a client session")
    assert f"127.0.0.1:{port}" in text and ".rs:" not in text and "\n" not in text


def test_a_zenoh_config_file_that_does_not_parse_is_refused_with_where(tmp_path):
    bad = tmp_path / "zenoh.json5"
    bad.write_text('{ mode: "peer", connect: [ }')
    with pytest.raises(ConfigError) as err:
        ZenohSettings(config_file=bad).config()
    text = str(err.value)
    assert text.startswith(f"zenoh config: {str(bad)!r}") and "1:" in text  # line:column
    assert ".rs:" not in text
