"""The real-time loop waits on the link's descriptor (select) instead of sleeping blind: a link
with ``fileno()`` wakes it when data arrives, so a command's round trip is measured to the µs.
The SLCAN pty link has one, like the serial pty."""

from __future__ import annotations

import os
import select

from firmware_link.can_link import SlcanPtyLink, slcan_line


def test_the_slcan_pty_link_wakes_a_select_when_a_line_arrives() -> None:
    link = SlcanPtyLink()
    try:
        fd = link.fileno()
        os.read(link.master, 64)  # python-can's open sequence
        assert select.select([fd], (), (), 0.0)[0] == []  # nothing yet: the wait would sleep
        os.write(link.master, slcan_line(0x41, bytes(range(8))))
        assert select.select([fd], (), (), 1.0)[0] == [fd]  # woken by the firmware's line
        assert link.recv(0.0) == [(0x41, bytes(range(8)))]
        assert select.select([fd], (), (), 0.0)[0] == []  # read: quiet again
    finally:
        link.close()
