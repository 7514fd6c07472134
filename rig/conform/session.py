"""A conversation with a firmware at the message level, for ``rig conform``.

No simulator: the rig plays the whole device itself, one frame at a time.
Every exchange is written down (what was sent, what came back) so that a
requirement's row can show it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from firmware_link import Link, LinkClosedError
from firmware_link.catalogue import PROTOCOL_VERSION, Catalogue
from firmware_link.cobs import cobs_encode
from firmware_link.framing import BAD_FRAME, crc16

CENTRE = 2048  # the ADC count of 0 deg / 0 A in the calibration the suite sends
#: the calibration and models the suite configures (docs/protocol.md's PARAM table)
DEG_PER_COUNT = 300.0 / 4096.0
AMPS_PER_COUNT = (3.3 / 4096.0) / 0.066


def base_params(n_joints: int) -> dict[str, float]:
    """The calibration and models the suite configures for a device of ``n_joints`` joints of the
    orthosis's class (docs/protocol.md's PARAM table): every joint alike, but joint 1's soft limits
    (+-40 deg, the others +-45 deg)."""
    js = range(1, n_joints + 1)
    p: dict[str, float] = {}
    for name, value in (("POT{}_ZERO_COUNTS", CENTRE), ("POT{}_DEG_PER_COUNT", DEG_PER_COUNT),
                        ("CUR{}_ZERO_COUNTS", CENTRE), ("CUR{}_AMPS_PER_COUNT", AMPS_PER_COUNT)):
        p.update({name.format(j): value for j in js})
    p.update({"MOTOR_R_OHM": 16.0, "MOTOR_KT_OUT": 0.435, "MOTOR_KE_OUT": 0.787, "SUPPLY_V": 12.0,
              "TAU_MAX": 0.29, "DUTY_MAX": 1.0, "BACKEMF_COMP": 1.0, "SPEED_FILTER_HZ": 25.0})
    for j in js:
        lim = 40.0 if j == 1 else 45.0
        p.update({f"Q{j}_MIN_DEG": -lim, f"Q{j}_MAX_DEG": lim})
    p.update({"POT_RAIL_MARGIN": 8.0, "CURRENT_MAX_A": 2.0, "OVERCURRENT_A": 0.6, "OVERCURRENT_MS": 200.0,
              "INTERACTION_LIMIT_NM": 0.25, "INTERACTION_MS": 20.0})
    for gain, value in (("KP", 1.0), ("KI", 0.0), ("KD", 0.0)):
        p.update({f"{gain}{j}": value for j in js})
    p.update({f"MODEL_M{j}": 2.3e-3 for j in js})
    p.update({"MODEL_G1_A": 0.0, "MODEL_G1_B": 0.0, "MODEL_FRIC_B": 0.0, "MODEL_FRIC_C": 0.0,
              "EST_KO": 50.0, "EST_SOURCE": 0.0, "EST_KIND": 0.0, "TRAJ_STEEPNESS": 10.0, "TRAJ_SHAPE": 0.0})
    return p


#: the orthosis's (2 joints)
BASE_PARAMS: dict[str, float] = base_params(2)


def fit(values: Sequence[Any], n: int, fill: Any) -> list[Any]:
    """``values`` for n joints: cut to n, or padded with ``fill`` (a check written for joint 1 and
    2 runs on any joint count)."""
    return list(values[:n]) + [fill] * (n - len(values))


@dataclass
class Answer:
    """What came back after one frame (or a burst): every message, decoded."""

    messages: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    rtt_s: float | None = None  # to the first COMMAND

    @property
    def commands(self) -> list[dict[str, Any]]:
        return [m for n, m in self.messages if n == "COMMAND"]

    @property
    def command(self) -> dict[str, Any] | None:
        c = self.commands
        return c[0] if c else None

    def first(self, name: str) -> dict[str, Any] | None:
        return next((m for n, m in self.messages if n == name), None)

    def names(self) -> list[str]:
        return [n for n, _ in self.messages]


def describe_command(c: dict[str, Any] | None) -> str:
    if c is None:
        return "no COMMAND"
    state = {0: "IDLE", 1: "RUN", 2: "SAFE"}.get(int(c["state"]), str(c["state"]))
    duty = "/".join(f"{c[f'duty{j}']:.4f}" for j in range(1, n_duties(c) + 1))
    return f"COMMAND(echo {int(c['tick_echo'])}, {state}, faults {int(c['faults']):#06x}, duty {duty})"


def n_duties(c: dict[str, Any]) -> int:
    """How many joints a COMMAND has (duty1..dutyN)."""
    n = 0
    while f"duty{n + 1}" in c:
        n += 1
    return n


class Session:
    """The rig's side of the wire, frame by frame.

    Parameters
    ----------
    link
        An open link (a pty to a host firmware, or ``serial://…`` to a board).
    cat
        The catalogue.
    alive
        Whether the firmware process still runs (always True for a board).
    quiet_s
        How long to listen after an answer for anything more (a frame the
        firmware should have ignored shows up here).
    """

    def __init__(self, link: Link, cat: Catalogue, *, alive: Callable[[], bool] = lambda: True,
                 quiet_s: float = 0.01, timeout_s: float = 0.5) -> None:
        self.link = link
        self.cat = cat
        self.alive = alive
        self.quiet_s = quiet_s
        self.timeout_s = timeout_s
        self.names = {c.frame_id: n for n, c in cat.by_name.items()}
        self.param_ids = cat.choices("PARAM", "param_id")
        #: the device's joint count (SENSOR's adc_pot1..N) and the suite's parameters for it
        self.n = sum(1 for sig in cat["SENSOR"].signals if sig.name.startswith("adc_pot"))
        self.base = base_params(self.n)
        #: COMMAND.faults bit by name (firmware_link.devicecat.fault_names): POT1, DIAG2, ...
        from firmware_link.devicecat import fault_names

        self.bits = {name: 1 << i for i, name in enumerate(fault_names(self.n))}
        self.bad_received = 0  # frames from the firmware that did not decode
        self.unexpected_ids: list[str] = []  # rig-to-firmware ids the firmware sent
        self.rtts: list[float] = []

    # -- sending -----------------------------------------------------------------
    def frame(self, name: str, *raw: float) -> bytes:
        codec = self.cat[name]
        return self.link.encode(codec.frame_id, codec.encode(*raw))

    def send(self, name: str, *raw: float) -> None:
        codec = self.cat[name]
        self.link.send(codec.frame_id, codec.encode(*raw))

    def send_raw(self, data: bytes) -> None:
        self.link.send_framed(data)

    def sensor_payload(self, tick: int, pot: Sequence[int] = (), cur: Sequence[int] = (),
                       status: int = 0) -> bytes:
        """SENSOR's payload: the N pots, then the N currents (a shorter list: the rest at CENTRE)."""
        return self.cat["SENSOR"].encode(tick & 0xFFF, status, *fit(pot, self.n, CENTRE),
                                         *fit(cur, self.n, CENTRE))

    def sensor_frame(self, tick: int, pot: Sequence[int] = (), cur: Sequence[int] = (),
                     status: int = 0) -> bytes:
        return self.link.encode(self.cat["SENSOR"].frame_id, self.sensor_payload(tick, pot, cur, status))

    def framed(self, msg_id: int, payload: bytes, crc: int | None = None, swap_crc: bool = False) -> bytes:
        """A serial frame built by hand: any id, any payload, any CRC."""
        raw = bytes((msg_id,)) + payload
        c = crc16(raw) if crc is None else crc
        tail = c.to_bytes(2, "big" if swap_crc else "little")
        return cobs_encode(raw + tail) + b"\x00"

    # -- receiving ---------------------------------------------------------------
    def listen(self, *, until_command: int = 1, timeout: float | None = None,
               quiet: float | None = None) -> Answer:
        """Read until ``until_command`` COMMANDs arrived (or ``timeout``), then for ``quiet`` more."""
        ans = Answer()
        t0 = time.perf_counter()
        deadline = t0 + (self.timeout_s if timeout is None else timeout)
        quiet = self.quiet_s if quiet is None else quiet
        end_quiet: float | None = t0 + quiet if until_command <= 0 else None
        while True:
            now = time.perf_counter()
            limit = end_quiet if end_quiet is not None else deadline
            if now >= limit:
                break
            try:
                msgs = self.link.recv(min(limit - now, 0.05))
            except LinkClosedError:
                break
            for mid, payload in msgs:
                if mid == BAD_FRAME:
                    self.bad_received += 1
                    continue
                name = self.names.get(mid, hex(mid))
                if name in ("HELLO", "PARAM", "WAYPOINT", "CONFIG", "SENSOR", "CLOCK"):
                    self.unexpected_ids.append(name)
                ans.messages.append((name, self.cat.decode_physical(mid, payload)))
                if name == "COMMAND" and ans.rtt_s is None:
                    ans.rtt_s = time.perf_counter() - t0
            if end_quiet is None and len(ans.commands) >= until_command:
                end_quiet = time.perf_counter() + quiet
            if not msgs and not self.alive():
                break
        return ans

    def drain(self, quiet: float = 0.02) -> Answer:
        """Everything that arrives within ``quiet`` seconds."""
        return self.listen(until_command=0, timeout=quiet, quiet=quiet)

    def exchange(self, *frames: bytes, until_command: int = 1, timeout: float | None = None,
                 quiet: float | None = None) -> Answer:
        for f in frames:
            self.send_raw(f)
        ans = self.listen(until_command=until_command, timeout=timeout, quiet=quiet)
        if ans.rtt_s is not None:
            self.rtts.append(ans.rtt_s)
        return ans

    def tick(self, k: int, pot: Sequence[int] = (), cur: Sequence[int] = (),
             status: int = 0, quiet: float | None = 0.0) -> Answer:
        """SENSOR(k); return what came back, up to the first COMMAND."""
        return self.exchange(self.sensor_frame(k, pot, cur, status), quiet=quiet)

    def clock(self, k: int, reason: int = 1, quiet: float | None = 0.0, answered: bool = True) -> Answer:
        f = self.frame("CLOCK", k & 0xFFF, reason, k)
        if not answered:
            self.send_raw(f)
            return Answer()
        return self.exchange(f, quiet=quiet)

    # -- the handshake -------------------------------------------------------------
    def hello(self, pacing: int = 0, timeout: float = 2.0) -> dict[str, Any] | None:
        """HELLO until IDENT (every 0.2 s, at most ``timeout``); the IDENT or None."""
        self.drain(0.0)
        hello = self.frame("HELLO", PROTOCOL_VERSION, 1000, pacing)
        deadline = time.perf_counter() + timeout
        while time.perf_counter() < deadline:
            self.send_raw(hello)
            end = min(deadline, time.perf_counter() + 0.2)
            while time.perf_counter() < end:
                try:
                    msgs = self.link.recv(end - time.perf_counter())
                except LinkClosedError:
                    return None
                for mid, payload in msgs:
                    if mid == BAD_FRAME:
                        self.bad_received += 1
                    elif self.names.get(mid) == "IDENT":
                        return self.cat.decode_physical(mid, payload)
            if not self.alive():
                return None
        return None

    def configure(self, params: Mapping[str | int, float] | None = None,
                  waypoints: Sequence[tuple[float, ...]] = ((0.0, 0.0, 0.0),), *,
                  controller: int = 0, period: int = 1, link_timeout_ms: int = 50,
                  bad_frame_limit: int = 10, level: int = 0, start: int = 1,
                  n_params: int | None = None, base: bool = True, pacing: int = 0,
                  hello: bool = True) -> dict[str, Any] | None:
        """HELLO, PARAMs (the base set, then ``params``), WAYPOINTs (t, q1, q2, ...: cut or padded
        with 0 to the device's joints), CONFIG; the CONFIG_ACK or None."""
        if hello and self.hello(pacing) is None:
            return None
        merged: dict[str | int, float] = {}
        if base:
            merged.update(self.base)
        merged.update(params or {})
        for name, value in merged.items():
            pid = self.param_ids[name] if isinstance(name, str) else name
            self.send("PARAM", pid, value)
        wp = self.cat["WAYPOINT"]
        for i, (t, *qs) in enumerate(waypoints):
            self.send("WAYPOINT", i, wp.raw("t", t),
                      *(wp.raw(f"q{j}", q) for j, q in enumerate(fit(qs, self.n, 0.0), start=1)))
        self.send("CONFIG", controller, period, link_timeout_ms, bad_frame_limit, len(waypoints),
                  len(merged) if n_params is None else n_params, start, level)
        deadline = time.perf_counter() + 1.0
        while time.perf_counter() < deadline:
            try:
                msgs = self.link.recv(deadline - time.perf_counter())
            except LinkClosedError:
                return None
            for mid, payload in msgs:
                if self.names.get(mid) == "CONFIG_ACK":
                    return self.cat.decode_physical(mid, payload)
            if not msgs and not self.alive():
                return None
        return None
