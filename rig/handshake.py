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


class _Exited(Exception):
    pass


#: the decoder's error counters, each with what one of them is ("frame", "block", "run") and the
#: rest of its sentence: what arrived and the likely fix
_BAD_FRAMES = (
    ("crc_errors", "frame", "with a bad CRC arrived: check the CRC's byte order (low byte first) and "
     "that it is CRC-16/CCITT-FALSE (0x1021, init 0xFFFF) over id and payload"),
    ("cobs_errors", "block", "with invalid COBS arrived: check the COBS encoder"),
    ("length_errors", "frame", "of the wrong length arrived: each payload is exactly its catalogue length"),
    ("unknown_ids", "frame", "with an id outside the catalogue arrived"),
    ("overflows", "run", "of bytes without a 0x00 delimiter arrived: frames end with 0x00"),
)


def bad_frames_seen(link: Link) -> str | None:
    """What the rig could not decode from the firmware, with the likely fix; None when nothing."""
    dec = getattr(link, "decoder", None)
    if dec is None:
        return None
    parts = []
    for counter, noun, rest in _BAD_FRAMES:
        n = getattr(dec, counter)
        if n:
            parts.append(f"{n} {noun}{'s' if n != 1 else ''} {rest}")
    return "; ".join(parts) or None


def exited_text(exit_code: Callable[[], int | None]) -> str:
    from rig.processes import describe_exit

    return f"the firmware exited during the handshake ({describe_exit(exit_code())})"


def _wait_for(link: Link, msg_id: int, deadline: float, alive: Callable[[], bool],
              what: str) -> bytes | None:
    """The payload of ``msg_id``, or None at the deadline; _Exited when the firmware is gone."""
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        try:
            msgs = link.recv(min(left, HELLO_INTERVAL_S / 4))
        except LinkClosedError as err:
            raise _Exited(f"it closed the link ({err})") from err
        for mid, payload in msgs:
            if mid == msg_id:
                return payload
        if not alive():
            raise _Exited(what)


def handshake(link: Link, cat: Catalogue, cfg: LinkConfig, params: dict[str, float],
              waypoints: Sequence[Sequence[float]], *, timeout: float = 5.0,
              alive: Callable[[], bool] = lambda: True,
              exit_code: Callable[[], int | None] | None = None) -> FirmwareIdentity:
    """Run the handshake; return the firmware's identity or raise HandshakeError.

    ``exit_code`` (the process's, None while it runs) lets the error say how a
    firmware that exits during the handshake ended."""
    try:
        return _handshake(link, cat, cfg, params, waypoints, timeout, alive)
    except _Exited as err:
        why = exited_text(exit_code) if exit_code is not None else "the firmware exited during the handshake"
        seen = bad_frames_seen(link)
        raise HandshakeError(f"{why}, before sending {err}" + (f"; {seen}" if seen else "")) from None


def _handshake(link: Link, cat: Catalogue, cfg: LinkConfig, params: dict[str, float],
               waypoints: Sequence[Sequence[float]], timeout: float,
               alive: Callable[[], bool]) -> FirmwareIdentity:
    pacing = cat.choices("HELLO", "pacing")[cfg.pacing]
    hello = cat.encode_physical("HELLO", {"protocol_version": PROTOCOL_VERSION,
                                          "tick_rate_hz": cfg.tick_rate_hz, "pacing": pacing})
    ident_id = cat["IDENT"].frame_id
    deadline = time.monotonic() + timeout
    payload = None
    while payload is None:
        link.send(cat["HELLO"].frame_id, hello)
        until = min(deadline, time.monotonic() + HELLO_INTERVAL_S)
        payload = _wait_for(link, ident_id, until, alive, "IDENT")
        if payload is None and time.monotonic() >= deadline:
            seen = bad_frames_seen(link)
            if seen:
                raise HandshakeError(f"no valid IDENT within {timeout:.1f} s on {link.url}: {seen}")
            raise HandshakeError(
                f"the firmware did not answer HELLO within {timeout:.1f} s on {link.url}; "
                "is it running and speaking protocol "
                f"{PROTOCOL_VERSION} at the right baud rate?")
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
    qs = [f"q{j}" for j in range(1, len(waypoints[0]))] if waypoints else []
    for i, w in enumerate(waypoints):
        if len(w) != len(qs) + 1:
            raise HandshakeError(f"waypoint {i} has {len(w) - 1} angles, waypoint 0 {len(qs)}: one per joint")
        link.send(wp.frame_id, wp.encode(i, wp.raw("t", w[0]), *(wp.raw(q, x) for q, x in zip(qs, w[1:],
                                                                                            strict=True))))
    controller = cat.choices("CONFIG", "controller")
    if cfg.controller not in controller:
        raise HandshakeError(f"controller {cfg.controller!r} is not in the catalogue "
                             f"({', '.join(controller)})")
    conf = cat["CONFIG"]
    link.send(conf.frame_id, conf.encode(controller[cfg.controller], cfg.control_period_ticks,
                                         cfg.link_timeout_ms, cfg.bad_frame_limit, len(waypoints),
                                         len(params), 1, cfg.telemetry_level))
    raw_ack = _wait_for(link, cat["CONFIG_ACK"].frame_id, time.monotonic() + timeout, alive, "CONFIG_ACK")
    if raw_ack is None:
        seen = bad_frames_seen(link)
        raise HandshakeError(f"no CONFIG_ACK within {timeout:.1f} s of CONFIG"
                             + (f": {seen}" if seen else ""))
    ack = cat.decode_physical(cat["CONFIG_ACK"].frame_id, raw_ack)
    if ack["result"] != 0:
        raise HandshakeError(config_refusal(cat, ack, params, waypoints))
    return fid


def config_refusal(cat: Catalogue, ack: dict[str, float], params: dict[str, float],
                   waypoints: Sequence[Sequence[float]]) -> str:
    """One line for a refused CONFIG: the result's name and what it refers to."""
    names = {v: k for k, v in cat.choices("CONFIG_ACK", "result").items()}
    result = names.get(int(ack["result"]), str(ack["result"]))
    why = f"the firmware rejected CONFIG: {result}"
    pid = int(ack.get("bad_param_id", 0xFFFF))
    wp = int(ack.get("bad_waypoint", 0xFF))
    if result == "BAD_PARAM_VALUE" and pid != 0xFFFF:
        pname = {v: k for k, v in cat.choices("PARAM", "param_id").items()}.get(pid)
        if pname is None:
            why += f" for PARAM id {pid}, which the catalogue does not define"
        elif pname == "CONTROLLER_JOINTS":
            value = f" = {params[pname]:g}" if pname in params else ""
            why += (f" for PARAM {pid} ({pname}){value}, the joints under test: the firmware does not "
                    "know it (one older than this catalogue: rebuild it), or not with this controller "
                    "(the ASMC runs on every joint); docs/protocol.md \"Joints under test\"")
        else:
            value = f" = {params[pname]:g}" if pname in params else ""
            why += (f" for PARAM {pid} ({pname}){value}: outside the range the firmware accepts "
                    "(docs/protocol.md lists each parameter's range)")
    elif result == "WAYPOINT_COUNT" and wp != 0xFF and wp < len(waypoints):
        w = waypoints[wp]
        angles = "".join(f", q{j} {x:g}°" for j, x in enumerate(w[1:], start=1))
        why += f" at WAYPOINT {wp} (t {w[0]:g} s{angles})"
    elif result == "WAYPOINT_COUNT":
        why += f" ({len(waypoints)} waypoints; their times must increase strictly)"
    return why + f" (it received {int(ack['params_received'])} of {len(params)} parameters)"
