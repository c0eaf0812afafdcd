"""Connection URLs as users write them, and the one-line errors for the ones that are not."""

from __future__ import annotations

import pytest

from cableflight.mavlink.transport import Endpoint, LinkError, parse_endpoint


@pytest.mark.parametrize(
    ("url", "endpoint"),
    [
        ("tcp:127.0.0.1:5760", Endpoint("tcp", "127.0.0.1", 5760)),
        ("udpin:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),
        ("udpout:192.168.1.10:14550", Endpoint("udpout", "192.168.1.10", 14550)),
        ("udp:0.0.0.0:14550", Endpoint("udpin", "0.0.0.0", 14550)),
        ("/dev/ttyTHS0,921600", Endpoint("serial", device="/dev/ttyTHS0", baud=921600)),
        ("/dev/ttyACM0", Endpoint("serial", device="/dev/ttyACM0", baud=921600)),
        ("serial:/dev/ttyUSB0:57600", Endpoint("serial", device="/dev/ttyUSB0", baud=57600)),
    ],
)
def test_urls_users_write(url: str, endpoint: Endpoint) -> None:
    assert parse_endpoint(url) == endpoint


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("http://x:80", "not a connection URL"),
        ("tcp:5760", "missing HOST:PORT"),
        ("tcp:localhost:port", "port 'port' is not a number"),
        ("udpin:0.0.0.0:70000", "port 70000 out of range"),
        ("/dev/ttyS0,fast", "baud rate 'fast' is not a number"),
    ],
)
def test_bad_urls_are_named(url: str, message: str) -> None:
    with pytest.raises(LinkError) as err:
        parse_endpoint(url)
    assert repr(url) in str(err.value) and message in str(err.value)
