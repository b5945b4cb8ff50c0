"""Connection URL parsing: the accepted forms and clear errors for the rest."""

from __future__ import annotations

import pytest

from gcs.links import LinkUrl, LinkUrlError, parse_link_url

pytestmark = pytest.mark.unit


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin://0.0.0.0:14540", LinkUrl("udpin", "0.0.0.0", 14540)),
        ("udpout://127.0.0.1:14580", LinkUrl("udpout", "127.0.0.1", 14580)),
        ("tcp://localhost:5760", LinkUrl("tcp", "localhost", 5760)),
        ("udpin:0.0.0.0:14550", LinkUrl("udpin", "0.0.0.0", 14550)),  # pymavlink style
        ("UDPOUT://10.1.2.3:1", LinkUrl("udpout", "10.1.2.3", 1)),
        ("udpin://[::1]:14540", LinkUrl("udpin", "::1", 14540)),
        ("udpin://127.0.0.1:0", LinkUrl("udpin", "127.0.0.1", 0)),
    ],
)
def test_parses_good_urls(url: str, expected: LinkUrl) -> None:
    assert parse_link_url(url) == expected


@pytest.mark.parametrize(
    ("url", "reason"),
    [
        ("", "empty"),
        ("127.0.0.1", "no scheme"),
        ("serial:///dev/ttyUSB0:57600", "unknown scheme"),
        ("udp6://host:1", "unknown scheme"),
        ("udpin://0.0.0.0", "host:port"),
        ("udpout://:14550", "host:port"),
        ("udpout://host:abc", "not a number"),
        ("tcp://host:70000", "outside"),
        ("udpout://host:0", "outside"),
        ("tcp://a:b:c", "host:port"),
    ],
)
def test_rejects_bad_urls_with_reason(url: str, reason: str) -> None:
    with pytest.raises(LinkUrlError) as info:
        parse_link_url(url)
    assert reason in str(info.value)
    assert info.value.url == url


def test_str_round_trips() -> None:
    for text in ("udpin://0.0.0.0:14540", "tcp://[::1]:5760"):
        assert str(parse_link_url(text)) == text
