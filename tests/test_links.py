"""Links by URL, bandwidth budget, and the contract every stream link keeps."""

from __future__ import annotations

import pytest

from firmware_link import BandwidthError, LinkUrlError, load_catalogue, open_link
from firmware_link.links import check_serial_budget

CAT = load_catalogue()


def test_115200_baud_is_refused_with_the_arithmetic() -> None:
    with pytest.raises(BandwidthError) as exc:
        check_serial_budget(115200, 1000, 1)
    msg = str(exc.value)
    assert "115200 baud cannot carry 1000 Hz" in msg
    assert "13 bytes (SENSOR)" in msg and "39 bytes back" in msg
    assert "390000 bit/s up" in msg


def test_921600_baud_carries_1_khz() -> None:
    b = check_serial_budget(921600, 1000, 1)
    assert b["up_bps"] == 390_000
    assert b["utilisation"] < 0.5


def test_longer_control_period_lowers_the_uplink() -> None:
    assert check_serial_budget(460800, 1000, 10)["up_bps"] == 39_000


def test_loop_url_refuses_low_baud() -> None:
    link = open_link("loop://?baud=115200")
    with pytest.raises(BandwidthError):
        link.check_bandwidth(1000, 1)
    link.close()


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("ftp://x", "unknown link"),
        ("serial:///dev/ttyACM0?baud=fast", "baud must be an integer"),
        ("serial:///dev/ttyACM0?baud=0", "baud must be positive"),
        ("serial:///dev/ttyACM0?parity=E", "unknown option"),
        ("serial://?baud=921600", "no device path"),
    ],
)
def test_bad_urls(url: str, match: str) -> None:
    with pytest.raises(LinkUrlError, match=match):
        open_link(url)


@pytest.mark.parametrize("url", ["loop://?baud=921600", "pty"])
def test_stream_link_contract(url: str) -> None:
    """Messages sent come back decoded (loop) or reach the other end (pty)."""
    import os

    link = open_link(url)
    sensor = CAT["SENSOR"]
    payload = sensor.encode(7, 0, 1, 2, 3, 4)
    if url == "pty":
        # play the firmware's side on the slave
        assert link.slave_path.startswith("/dev/")
        fd = os.open(link.slave_path, os.O_RDWR | os.O_NOCTTY)
        link.send(sensor.frame_id, payload)
        data = os.read(fd, 64)
        os.write(fd, data)
        os.close(fd)
    else:
        link.send(sensor.frame_id, payload)
    got = link.recv(1.0)
    assert got == [(sensor.frame_id, payload)]
    s = link.stats.as_dict()
    assert s["tx_frames"] == 1 and s["rx_frames"] == 1 and s["tx_bytes"] == 13
    link.close()
