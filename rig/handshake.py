"""HELLO / PARAM / WAYPOINT / CONFIG, as docs/protocol.md describes it.

1. The rig sends HELLO every 200 ms until IDENT comes back (the firmware
   may still be opening its port); protocol versions must match.
2. PARAM for every parameter, WAYPOINT for every waypoint, then CONFIG with
   the counts and ``start = 1``.
3. CONFIG_ACK must say OK and confirm the number of parameters received.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from firmware_link import Link, LinkClosedError
from firmware_link.catalogue import PROTOCOL_VERSION, Catalogue
from rig.errors import HandshakeError

HELLO_INTERVAL_S = 0.2


@dataclass(frozen=True)
class FirmwareIdentity:
    protocol_version: int
    version: str
    max_waypoints: int


@dataclass(frozen=True)
class LinkConfig:
    controller: str
    control_period_ticks: int
    link_timeout_ms: int
    bad_frame_limit: int
    pacing: str = "LOCKSTEP"
    tick_rate_hz: int = 1000
    telemetry_level: int = 0


def _wait_for(link: Link, msg_id: int, deadline: float, alive: Callable[[], bool],
              what: str) -> bytes:
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise HandshakeError(f"no {what} from the firmware")
        try:
            msgs = link.recv(min(left, HELLO_INTERVAL_S))
        except LinkClosedError as err:
            raise HandshakeError(f"the firmware closed the link during the handshake ({err})") from err
        for mid, payload in msgs:
            if mid == msg_id:
                return payload
        if not alive():
            raise HandshakeError(f"the firmware exited before sending {what}")


def handshake(link: Link, cat: Catalogue, cfg: LinkConfig, params: dict[str, float],
              waypoints: Sequence[tuple[float, float, float]], *, timeout: float = 5.0,
              alive: Callable[[], bool] = lambda: True) -> FirmwareIdentity:
    """Run the handshake; return the firmware's identity or raise HandshakeError."""
    pacing = cat.choices("HELLO", "pacing")[cfg.pacing]
    hello = cat.encode_physical("HELLO", {"protocol_version": PROTOCOL_VERSION,
                                          "tick_rate_hz": cfg.tick_rate_hz, "pacing": pacing})
    ident_id = cat["IDENT"].frame_id
    deadline = time.monotonic() + timeout
    payload = None
    while payload is None:
        link.send(cat["HELLO"].frame_id, hello)
        try:
            payload = _wait_for(link, ident_id, min(deadline, time.monotonic() + HELLO_INTERVAL_S),
                                alive, "IDENT")
        except HandshakeError:
            if time.monotonic() >= deadline or not alive():
                raise HandshakeError(
                    f"the firmware did not answer HELLO within {timeout:.1f} s on {link.url}; "
                    "is it running and speaking protocol "
                    f"{PROTOCOL_VERSION} at the right baud rate?") from None
    ident = cat.decode_physical(ident_id, payload)
    if ident["protocol_version"] != PROTOCOL_VERSION:
        raise HandshakeError(
            f"firmware speaks protocol {ident['protocol_version']}, the rig {PROTOCOL_VERSION}: "
            "rebuild one of them from the same catalogue")
    fid = FirmwareIdentity(int(ident["protocol_version"]),
                           f"{ident['fw_major']}.{ident['fw_minor']}.{ident['fw_patch']}",
                           int(ident["max_waypoints"]))
    if len(waypoints) > fid.max_waypoints:
        raise HandshakeError(f"{len(waypoints)} waypoints, but the firmware holds at most "
                             f"{fid.max_waypoints}")

    ids = cat.choices("PARAM", "param_id")
    param = cat["PARAM"]
    for name, value in params.items():
        if name not in ids:
            raise HandshakeError(f"unknown firmware parameter {name}; the catalogue has "
                                 f"{', '.join(sorted(ids))}")
        if not math.isfinite(value):
            raise HandshakeError(f"firmware parameter {name} = {value} is not finite")
        link.send(param.frame_id, param.encode(ids[name], value))
    wp = cat["WAYPOINT"]
    for i, (t, q1, q2) in enumerate(waypoints):
        link.send(wp.frame_id, wp.encode(i, wp.raw("t", t), wp.raw("q1", q1), wp.raw("q2", q2)))
    controller = cat.choices("CONFIG", "controller")
    if cfg.controller not in controller:
        raise HandshakeError(f"controller {cfg.controller!r} is not in the catalogue "
                             f"({', '.join(controller)})")
    conf = cat["CONFIG"]
    link.send(conf.frame_id, conf.encode(controller[cfg.controller], cfg.control_period_ticks,
                                         cfg.link_timeout_ms, cfg.bad_frame_limit, len(waypoints),
                                         len(params), 1, cfg.telemetry_level))
    ack = cat.decode_physical(cat["CONFIG_ACK"].frame_id,
                              _wait_for(link, cat["CONFIG_ACK"].frame_id, time.monotonic() + timeout,
                                        alive, "CONFIG_ACK"))
    if ack["result"] != 0:
        names = {v: k for k, v in cat.choices("CONFIG_ACK", "result").items()}
        raise HandshakeError(f"the firmware rejected CONFIG: {names.get(int(ack['result']), ack['result'])} "
                             f"(it received {ack['params_received']} of {len(params)} parameters)")
    return fid
