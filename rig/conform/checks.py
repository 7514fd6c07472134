"""The requirements of ``rig conform``, one function each (docs/conformance.md).

Each check talks to the firmware through a :class:`~rig.conform.session.Session`
and returns a :class:`Row`: what was sent, what came back, whether that is
what docs/protocol.md and docs/safety.md require, and the evidence. A check
starts with its own HELLO and CONFIG, so a firmware that fails one row is
given a clean start on the next.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from firmware_link.catalogue import PROTOCOL_VERSION
from rig.conform.session import (
    AMPS_PER_COUNT,
    CENTRE,
    DEG_PER_COUNT,
    Answer,
    Session,
    describe_command,
    fit,
)
from rig.safety import REQUIREMENTS
from rig.trajectory import SigmoidTrajectory

RUN, SAFE = 1, 2
#: COMMAND.faults bits by name: the device's layout (firmware_link.devicecat.fault_names, the
#: session's ``bits``); LINK_SILENCE and BAD_FRAMES are bits 0 and 1 on every device
LINK_SILENCE, BAD_FRAMES = 1 << 0, 1 << 1
RECOVER_FRAMES = 20
DEADLINE_MS = {r.sr: r.deadline_ms for r in REQUIREMENTS}
SR_TITLE = {r.sr: r.title for r in REQUIREMENTS}


@dataclass
class Row:
    id: str
    title: str
    sent: str
    received: str
    passed: bool
    evidence: str

    def as_dict(self) -> dict[str, Any]:
        return {"id": self.id, "title": self.title, "passed": self.passed, "evidence": self.evidence,
                "sent": self.sent, "received": self.received}


class Failed(Exception):
    """A check found the firmware out of the protocol; the message is the evidence."""


def _need(cond: bool, why: str) -> None:
    if not cond:
        raise Failed(why)


def _configure(s: Session, **kw: Any) -> None:
    ack = s.configure(**kw)
    _need(ack is not None, "no CONFIG_ACK to a valid configuration")
    assert ack is not None
    _need(int(ack["result"]) == 0, f"a valid configuration refused: CONFIG_ACK result {int(ack['result'])}, "
                                   f"bad_param_id {int(ack['bad_param_id'])}")


def _cmd(a: Answer, what: str) -> dict[str, Any]:
    c = a.command
    _need(c is not None, f"no COMMAND answered {what}")
    assert c is not None
    return c


def _state(c: dict[str, Any]) -> int:
    return int(c["state"])


def _faults(c: dict[str, Any]) -> int:
    return int(c["faults"])


def _run_ticks(s: Session, first: int, n: int, **kw: Any) -> list[dict[str, Any]]:
    return [_cmd(s.tick(k, **kw), f"SENSOR({k})") for k in range(first, first + n)]


# -- the handshake, the messages, the wire ----------------------------------------------

def check_handshake(s: Session) -> tuple[str, str, str]:
    """HELLO(protocol 2, 1000 Hz, lockstep) until IDENT; the base PARAMs, one WAYPOINT, CONFIG(PID)."""
    ident = s.hello(timeout=5.0)
    _need(ident is not None, "no IDENT within 5 s of HELLO")
    assert ident is not None
    got = (f"IDENT protocol {int(ident['protocol_version'])}, firmware {int(ident['fw_major'])}."
           f"{int(ident['fw_minor'])}.{int(ident['fw_patch'])}, {int(ident['max_waypoints'])} waypoints, "
           f"controllers {int(ident['controllers']):#04x}")
    _need(int(ident["protocol_version"]) == PROTOCOL_VERSION,
          f"{got}: the rig speaks protocol {PROTOCOL_VERSION}")
    _need(int(ident["max_waypoints"]) >= 4, f"{got}: the suite needs 4 waypoints")
    _need(int(ident["controllers"]) & 1 == 1, f"{got}: PID (controller 0) is required")
    ack = s.configure(hello=False)
    _need(ack is not None, f"{got}; no CONFIG_ACK")
    assert ack is not None
    n = len(s.base)
    _need(int(ack["result"]) == 0 and int(ack["params_received"]) == n,
          f"CONFIG_ACK result {int(ack['result'])}, params_received {int(ack['params_received'])} of {n}")
    _need(int(ack["bad_param_id"]) == 0xFFFF and int(ack["bad_waypoint"]) == 0xFF,
          f"CONFIG_ACK OK but bad_param_id {int(ack['bad_param_id'])}, "
          f"bad_waypoint {int(ack['bad_waypoint'])} "
          "(0xFFFF and 0xFF mean none)")
    return (f"HELLO(protocol 2, 1000 Hz, lockstep); {n} PARAM, 1 WAYPOINT, CONFIG(PID, period 1)",
            f"{got}; CONFIG_ACK OK with {n} parameters", "version and counts as docs/protocol.md says")


def check_lengths(s: Session) -> tuple[str, str, str]:
    """CONFIG at telemetry level 0 then 1; SENSOR(0..2) at each."""
    seen = []
    for level, want in ((0, ["TELEM_REF", "TELEM_CTRL", "COMMAND"]),
                        (1, ["TELEM_REF", "TELEM_CTRL", "TELEM_GAIN", "TELEM_IMP", "COMMAND"])):
        _configure(s, level=level)
        bad0 = s.bad_received
        for k in range(3):
            a = s.tick(k, quiet=None)
            _need(s.bad_received == bad0, f"telemetry level {level}: {s.bad_received - bad0} frames from the "
                                          "firmware did not decode (a wrong length, CRC or COBS)")
            _need(a.names() == want, f"telemetry level {level}: SENSOR({k}) answered with "
                                     f"{', '.join(a.names()) or 'nothing'}; expected {', '.join(want)}")
        seen.append(f"level {level}: {', '.join(want)}")
    _need(not s.unexpected_ids, f"the firmware sent rig-to-firmware ids: {', '.join(s.unexpected_ids[:3])}")
    return ("CONFIG at telemetry level 0, then 1; SENSOR(0..2) each", "; ".join(seen),
            "every frame of its catalogue length, in the documented order")


def _sensor_counts(q_deg: float) -> int:
    return CENTRE + round(q_deg / DEG_PER_COUNT)


def check_scaling(s: Session) -> tuple[str, str, str]:
    """PID with Kp = 1 against a fixed reference (10°, -5°); pot1 at 0° then 1.0°."""
    _configure(s, waypoints=((0.0, 10.0, -5.0),))
    p, n = s.base, s.n
    js = range(1, n + 1)
    rows = []
    omega_f = 0.0
    prev_q: list[float] | None = None
    alpha = 1.0 - math.exp(-2.0 * math.pi * p["SPEED_FILTER_HZ"] * 0.001)
    for k, counts in enumerate((CENTRE, _sensor_counts(1.0), _sensor_counts(1.0))):
        a = s.tick(k, pot=(counts, CENTRE))
        c = _cmd(a, f"SENSOR({k})")
        ref, ctrl = a.first("TELEM_REF"), a.first("TELEM_CTRL")
        _need(ref is not None and ctrl is not None, f"SENSOR({k}): no TELEM_REF/TELEM_CTRL")
        assert ref is not None and ctrl is not None
        # joint 1 moves (its speed filter, its back-EMF term); the others stay at 0 (q_d: 10, -5, 0 ..)
        q = [math.radians((counts - CENTRE) * DEG_PER_COUNT)] + [0.0] * (n - 1)
        if prev_q is not None:
            omega_f += alpha * ((q[0] - prev_q[0]) / 0.001 - omega_f)
        prev_q = q
        qd_deg = fit([10.0, -5.0], n, 0.0)
        e = [q[j] - math.radians(qd_deg[j]) for j in range(n)]
        tau = [max(-p["TAU_MAX"], min(p["TAU_MAX"], -p[f"KP{j + 1}"] * e[j])) for j in range(n)]
        duty = [(p["MOTOR_R_OHM"] * tau[0] / p["MOTOR_KT_OUT"] + p["MOTOR_KE_OUT"] * omega_f) / p["SUPPLY_V"]]
        duty += [p["MOTOR_R_OHM"] * tau[j] / p["MOTOR_KT_OUT"] / p["SUPPLY_V"] for j in range(1, n)]
        want = {**{f"q_d{j}": qd_deg[j - 1] for j in js}, **{f"s{j}": e[j - 1] for j in js},
                **{f"tau{j}": tau[j - 1] for j in js}, **{f"duty{j}": duty[j - 1] for j in js}}
        tol = {**{f"q_d{j}": 0.011 for j in js}, **{f"s{j}": 2e-4 for j in js},
               **{f"tau{j}": 2e-5 for j in js}, **{f"duty{j}": 3e-4 for j in js}}
        got = {**{f"q_d{j}": float(ref[f"q_d{j}"]) for j in js},
               **{f"s{j}": float(ctrl[f"s{j}"]) for j in js},
               **{f"tau{j}": float(ctrl[f"tau{j}"]) for j in js},
               **{f"duty{j}": float(c[f"duty{j}"]) for j in js}}
        for f, w in want.items():
            _need(abs(got[f] - w) <= tol[f], f"SENSOR({k}) pot1 {counts}: {f} = {got[f]:.5g}, expected "
                                             f"{w:.5g} (docs/protocol.md: scaling, PID, torque to duty)")
        _need(_state(c) == RUN and all(int(c[f"enable{j}"]) == 1 for j in js),
              f"SENSOR({k}): {describe_command(c)}, expected RUN with {'both' if n == 2 else 'every'} "
              f"bridge{'s' if n > 1 else ''} enabled")
        taus = "/".join(f"{got['tau' + str(j)]:.4f}" for j in js)
        duties = "/".join(f"{got['duty' + str(j)]:.4f}" for j in js)
        rows.append(f"tick {k}: tau {taus} N.m, duty {duties}")
    return ("PID Kp = 1, one waypoint (10°, -5°); SENSOR(0..2), pot1 at 0°, then 1.0°",
            "; ".join(rows), "q_d, s, tau and duty match docs/protocol.md's formulas to their resolution")


TRAJ_WAYPOINTS = ((0.0, 0.0, 0.0), (1.0, 20.0, -10.0), (2.5, -15.0, 5.0), (4.6, 0.0, 0.0))
TRAJ_TICKS = (0, 250, 500, 1000, 1400, 2000, 2900, 4100, 4400, 5000)


def check_trajectory(s: Session) -> tuple[str, str, str]:
    """Both shapes across four waypoints, sampled past the 12-bit wrap (tick 4096)."""
    worst = 0.0
    for shape_id, shape in ((0, "sigmoid"), (1, "cosine")):
        _configure(s, params={"TRAJ_SHAPE": float(shape_id), "TRAJ_STEEPNESS": 8.0},
                   waypoints=[(t, *fit([a, b] * s.n, s.n, 0.0)) for t, a, b in TRAJ_WAYPOINTS],
                   link_timeout_ms=65535)
        # a device of N joints: joints 1, 2, 3, .. take the two columns in turn
        wps = [(t, *fit([a, b] * s.n, s.n, 0.0)) for t, a, b in TRAJ_WAYPOINTS]
        ref = SigmoidTrajectory([(w[0], *(math.radians(x) for x in w[1:])) for w in wps], 8.0, shape)
        for k in TRAJ_TICKS:
            if k:
                s.clock(k - 1)
            a = s.tick(k)
            r = a.first("TELEM_REF")
            _need(r is not None, f"{shape}: no TELEM_REF answered SENSOR({k})")
            assert r is not None
            want = [math.degrees(w) for w in ref(k / 1000.0)[0]]
            have = [float(r[f"q_d{j}"]) for j in range(1, s.n + 1)]
            err = max(abs(h - w) for h, w in zip(have, want, strict=True))
            worst = max(worst, err)
            _need(err <= 0.02, f"{shape} at t = {k / 1000:.3f} s: q_d {'/'.join(f'{h:.2f}°' for h in have)}, "
                               f"the reference {'/'.join(f'{w:.2f}°' for w in want)} (docs/protocol.md: the "
                               "trajectory)")
    ticks = ", ".join(map(str, TRAJ_TICKS))
    return (f"4 waypoints, a = 8, both shapes; CLOCK(k-1) + SENSOR(k) for k in {ticks}",
            f"TELEM_REF.q_d within {worst:.3f}° of the reference", "both shapes' formulas, and the tick "
            "unwrapped past 4096")


def check_crc_cobs(s: Session) -> tuple[str, str, str]:
    """SENSOR(0) (zero bytes to stuff); SENSOR with a wrong CRC, with its CRC bytes swapped; SENSOR(1)."""
    _configure(s)
    a0 = s.tick(0)
    r0 = a0.first("TELEM_REF")
    _need(r0 is not None, "no TELEM_REF answered SENSOR(0) (its frame has zero bytes for COBS to stuff)")
    assert r0 is not None
    b0 = int(r0["bad_frames"])
    sensor = s.cat["SENSOR"]
    payload = s.sensor_payload(1)
    wrong = s.framed(sensor.frame_id, payload, crc=0x1234)
    swapped = s.framed(sensor.frame_id, payload, swap_crc=True)
    a = s.exchange(wrong, swapped, s.sensor_frame(1), quiet=None)
    c = _cmd(a, "SENSOR(1) after two frames with a bad CRC")
    _need(len(a.commands) == 1, f"{len(a.commands)} COMMANDs for one good SENSOR: a frame with a bad CRC "
                                "was answered")
    r = a.first("TELEM_REF")
    assert r is not None
    _need(int(r["bad_frames"]) - b0 == 2, f"TELEM_REF.bad_frames went {b0} -> {int(r['bad_frames'])}, "
                                          "expected +2 (a wrong CRC, a byte-swapped CRC)")
    _need(s.bad_received == 0, f"{s.bad_received} frames from the firmware failed the rig's CRC/COBS")
    return ("SENSOR(0) (zero bytes in its payload); a SENSOR with a wrong CRC, one with the CRC's bytes "
            "swapped, SENSOR(1)", f"{describe_command(c)}, bad_frames {b0} -> {int(r['bad_frames'])}",
            "frames with zero bytes decode; both bad CRCs discarded and counted; the firmware's own frames "
            "pass the rig's CRC")


def check_tick_echo(s: Session) -> tuple[str, str, str]:
    """SENSOR(0..49) at period 1; SENSOR(0..9) at period 3."""
    _configure(s)
    s.rtts.clear()
    n = 50
    for k in range(n):
        a = s.tick(k)
        c, r = _cmd(a, f"SENSOR({k})"), a.first("TELEM_REF")
        _need(int(c["tick_echo"]) == k, f"SENSOR({k}) answered with tick_echo {int(c['tick_echo'])}")
        _need(r is not None and int(r["tick"]) == k, f"SENSOR({k}): TELEM_REF.tick "
                                                     f"{None if r is None else int(r['tick'])}")
    rtt = sorted(s.rtts)
    p50, p99 = rtt[len(rtt) // 2] * 1e3, rtt[min(len(rtt) - 1, int(len(rtt) * 0.99))] * 1e3
    _configure(s, period=3)
    echoes = []
    for k in range(10):
        a = s.exchange(s.sensor_frame(k), until_command=1 if k % 3 == 0 else 0,
                       timeout=None if k % 3 == 0 else 0.0, quiet=None if k % 3 else 0.0)
        echoes += [int(c["tick_echo"]) for c in a.commands]
    _need(echoes == [0, 3, 6, 9], f"control period 3: answered ticks {echoes}, expected [0, 3, 6, 9]")
    return (f"SENSOR(0..{n - 1}) at period 1; SENSOR(0..9) at period 3",
            f"every echo right; round trip p50 {p50:.2f} ms, p99 {p99:.2f} ms; period 3 answered {echoes}",
            "COMMAND.tick_echo and TELEM_REF.tick = the tick answered, only control ticks answered, "
            "each before the next tick is sent (no tick of extra latency)")


def check_duplicates(s: Session) -> tuple[str, str, str]:
    """SENSOR(0..4); SENSOR(4) again, SENSOR(2), SENSOR(5); SENSOR(45)."""
    _configure(s)
    _run_ticks(s, 0, 5)
    a = s.exchange(s.sensor_frame(4), s.sensor_frame(2), s.sensor_frame(5), quiet=None)
    echoes = [int(c["tick_echo"]) for c in a.commands]
    _need(len(echoes) == 1, f"SENSOR(4) again, SENSOR(2), SENSOR(5): answered {echoes}, expected one answer "
                            "(a duplicate and an older tick are ignored)")
    a = s.tick(5 + 40, quiet=None)
    c = _cmd(a, "SENSOR(45) after a gap of 40 ticks")
    _need(len(a.commands) == 1 and _state(c) == RUN, f"a gap of 40 ticks (< the 50 ms timeout): "
                                                     f"{describe_command(c)}")
    return ("SENSOR(0..4), then SENSOR(4), SENSOR(2), SENSOR(5), then SENSOR(45)",
            f"one answer to the three, then {describe_command(c)}",
            "a duplicate and an older tick ignored; a forward jump advances the clock")


def check_bad_frames(s: Session) -> tuple[str, str, str]:
    """SENSOR(0); bad CRC, bad COBS, a SENSOR a byte short, 30 bytes without 0x00, empty blocks; SENSOR(1)."""
    _configure(s)
    r0 = s.tick(0).first("TELEM_REF")
    _need(r0 is not None, "no TELEM_REF")
    assert r0 is not None
    sensor = s.cat["SENSOR"]
    junk = [
        s.framed(sensor.frame_id, s.sensor_payload(1), crc=0),  # CRC
        b"\x05\x01\x02\x00",  # COBS: the code says 4 bytes follow, 2 do
        s.framed(sensor.frame_id, s.sensor_payload(1)[:-1]),  # length: a byte short
        b"\x55" * 30 + b"\x00",  # no delimiter for 30 bytes: one bad frame, resync at the 0x00
        b"\x00\x00\x00",  # empty blocks: not frames at all
    ]
    a = s.exchange(*junk, s.sensor_frame(1), quiet=None)
    c = _cmd(a, "SENSOR(1) right after the garbage (resynchronisation)")
    r = a.first("TELEM_REF")
    assert r is not None
    d = int(r["bad_frames"]) - int(r0["bad_frames"])
    _need(len(a.commands) == 1, f"after the garbage: {len(a.commands)} COMMANDs, {describe_command(c)}")
    _need(d == 4, f"TELEM_REF.bad_frames +{d}, expected +4 (CRC, COBS, length, overlong; empty blocks "
                  "are not frames)")
    _need(_state(c) == RUN, f"4 bad frames (< bad_frame_limit 10) made the state {describe_command(c)}")
    return (f"SENSOR(0); a bad CRC, bad COBS, a {len(s.sensor_payload(1)) - 1}-byte SENSOR, 30 bytes with no "
            "delimiter, 3 empty blocks; SENSOR(1)", f"{describe_command(c)}, bad_frames +{d}",
            "each bad frame counted once, empty blocks not at all, the next frame decoded")


def check_unknown_id(s: Session) -> tuple[str, str, str]:
    """SENSOR(0); frames with ids 0x7e and 0x30 and a valid CRC; SENSOR(1)."""
    _configure(s)
    r0 = s.tick(0).first("TELEM_REF")
    assert r0 is not None
    a = s.exchange(s.framed(0x7E, bytes(8)), s.framed(0x30, bytes(4)), s.sensor_frame(1), quiet=None)
    c = _cmd(a, "SENSOR(1) after two unknown ids")
    r = a.first("TELEM_REF")
    assert r is not None
    d = int(r["bad_frames"]) - int(r0["bad_frames"])
    _need(len(a.commands) == 1, f"{len(a.commands)} COMMANDs: a frame with an unknown id was answered")
    _need(d == 2, f"TELEM_REF.bad_frames +{d}, expected +2 (ids 0x7e and 0x30 are not in the catalogue)")
    return ("SENSOR(0); frames with ids 0x7e and 0x30 (valid CRC); SENSOR(1)",
            f"{describe_command(c)}, bad_frames +{d}", "an unknown id is a bad frame, counted, not answered")


def _ack(s: Session, **kw: Any) -> dict[str, Any]:
    ack = s.configure(**kw)
    _need(ack is not None, "no CONFIG_ACK")
    assert ack is not None
    return ack


BAD_PARAM_VALUE = 5


def check_param_unknown(s: Session) -> tuple[str, str, str]:
    """The base PARAMs plus PARAM id 999; CONFIG; SENSOR(0)."""
    ack = _ack(s, params={999: 1.0})
    got = f"CONFIG_ACK result {int(ack['result'])}, bad_param_id {int(ack['bad_param_id'])}"
    _need(int(ack["result"]) == BAD_PARAM_VALUE and int(ack["bad_param_id"]) == 999,
          f"{got}; expected BAD_PARAM_VALUE (5) naming 999")
    return ("the valid parameters plus PARAM id 999 = 1.0; CONFIG", got,
            "an unknown parameter refuses the CONFIG and names the id")


def check_param_range(s: Session) -> tuple[str, str, str]:
    """TAU_MAX = -1, DUTY_MAX = 1.5, MOTOR_KT_OUT = 0, KP1 = NaN, each in its own CONFIG."""
    out = []
    for name, value in (("TAU_MAX", -1.0), ("DUTY_MAX", 1.5), ("MOTOR_KT_OUT", 0.0), ("KP1", math.nan)):
        ack = _ack(s, params={name: value})
        pid = s.param_ids[name]
        got = f"{name} = {value:g}: result {int(ack['result'])}, bad_param_id {int(ack['bad_param_id'])}"
        _need(int(ack["result"]) == BAD_PARAM_VALUE and int(ack["bad_param_id"]) == pid,
              f"{got}; expected BAD_PARAM_VALUE (5) naming {pid}")
        out.append(got)
    return ("TAU_MAX = -1, DUTY_MAX = 1.5, MOTOR_KT_OUT = 0, KP1 = NaN, each in its own configuration",
            "; ".join(out), "a value outside the documented range refuses the CONFIG and names the id")


def _tau1_without(s: Session, name: str) -> float:
    """HELLO, every base parameter but ``name``, CONFIG; tau1 answering SENSOR(0) with q_d1 = 10°."""
    params = {k: v for k, v in s.base.items() if k != name}
    ack = _ack(s, params=params, base=False, waypoints=((0.0, 10.0, 0.0),))
    _need(int(ack["result"]) == 0 and int(ack["params_received"]) == len(params),
          f"HELLO, {len(params)} PARAM, CONFIG: result {int(ack['result'])}, params_received "
          f"{int(ack['params_received'])} (HELLO resets the count)")
    return float((s.tick(0).first("TELEM_CTRL") or {"tau1": math.nan})["tau1"])


def check_hello_reset(s: Session) -> tuple[str, str, str]:
    """KP1 left at its default after a fresh HELLO; KP1 = 0; HELLO; KP1 left at its default again."""
    fresh = _tau1_without(s, "KP1")
    _configure(s, params={"KP1": 0.0}, waypoints=((0.0, 10.0, 0.0),))
    zero = float((s.tick(0).first("TELEM_CTRL") or {"tau1": math.nan})["tau1"])
    _need(abs(zero) < 1e-4, f"KP1 = 0: tau1 = {zero:.4f}")
    again = _tau1_without(s, "KP1")
    _need(abs(again - fresh) <= 2e-5, f"KP1 not sent: tau1 {fresh:.4f} N.m after a first HELLO, {again:.4f} "
                                      "after KP1 = 0 and a HELLO; a HELLO must restore every default")
    return ("HELLO + all but KP1 + CONFIG, SENSOR(0); the same with KP1 = 0; HELLO + all but KP1 again",
            f"tau1 {fresh:.4f}, {zero:.4f}, {again:.4f} N.m",
            "the configuration after a HELLO depends only on what was sent after it")


def check_idle(s: Session) -> tuple[str, str, str]:
    """HELLO; SENSOR(0..4) with pot1 at the rail and DIAG1; CONFIG; SENSOR(0)."""
    if s.hello() is None:
        raise Failed("no IDENT")
    a = s.exchange(*(s.sensor_frame(k, pot=(0,), status=1) for k in range(5)), until_command=0,
                   timeout=0.0, quiet=0.03)
    _need(not a.commands, f"SENSOR before CONFIG answered: {describe_command(a.command)}")
    _configure(s, hello=False)
    c = _cmd(s.tick(0), "SENSOR(0) after CONFIG")
    _need(_state(c) == RUN and _faults(c) == 0, f"after CONFIG: {describe_command(c)}; the SENSOR frames "
                                                "before it must leave no fault")
    ack = _ack(s, n_params=1)
    _need(int(ack["result"]) != 0, f"CONFIG with n_params 1 ({len(s.base)} sent) accepted")
    a = s.exchange(s.sensor_frame(0), s.sensor_frame(1), until_command=0, timeout=0.0, quiet=0.03)
    _need(not a.commands, f"after a refused CONFIG, SENSOR answered: {describe_command(a.command)}")
    return ("HELLO; SENSOR(0..4) with pot1 at the rail and DIAG1; CONFIG; SENSOR(0); a CONFIG refused "
            "for its "
             "n_params; "
            "SENSOR(0..1)", f"nothing, then {describe_command(c)}; nothing after the refused CONFIG",
            "idle (before CONFIG, after a refused one) ignores SENSOR: not answered, no fault")


def check_watchdog_realtime(s: Session) -> tuple[str, str, str]:
    """HELLO(real time), CONFIG (50 ms); 150 ms of nothing; SENSOR(0..2); silence."""
    _configure(s, pacing=1)
    early = s.drain(0.15)
    _need(not early.commands, f"the wall-clock watchdog ran before the first tick: "
                              f"{describe_command(early.command)} 150 ms after CONFIG")
    for k in range(3):
        c = _cmd(s.tick(k), f"SENSOR({k})")
        _need(_state(c) == RUN, f"SENSOR({k}): {describe_command(c)}")
    t0 = time.perf_counter()
    a = s.listen(timeout=0.5, quiet=0.0)
    ms = (time.perf_counter() - t0) * 1e3
    safe = a.command
    _need(safe is not None, "no safe COMMAND within 500 ms of silence (link_timeout_ms 50)")
    assert safe is not None
    c = safe
    _need(_state(c) == SAFE and bool(_faults(c) & LINK_SILENCE),
          f"after the silence: {describe_command(c)}; expected SAFE with LINK_SILENCE")
    _need(40.0 <= ms <= 150.0, f"the safe COMMAND came {ms:.0f} ms into the silence (link_timeout_ms 50)")
    return ("HELLO(real time), CONFIG (50 ms); 150 ms of nothing; SENSOR(0..2); silence",
            f"nothing for 150 ms; RUN x3; {describe_command(c)} after {ms:.0f} ms",
            "the wall-clock watchdog starts at the first tick and trips at link_timeout_ms")


# -- safety requirements (docs/safety.md) -------------------------------------------------

def _until_safe(s: Session, first: int, n: int, bit: int, **kw: Any) -> tuple[int | None, dict[str, Any]]:
    """SENSOR(first..first+n-1) with the hazard; the tick whose answer first says SAFE with ``bit``."""
    c: dict[str, Any] = {}
    for k in range(first, first + n):
        c = _cmd(s.tick(k, **kw), f"SENSOR({k})")
        if _state(c) == SAFE and _faults(c) & bit:
            return k, c
    return None, c


def _sr(s: Session, sr: str, bit: int, hazard: dict[str, Any], n: int, params: dict[str, float] | None = None,
        latched: bool = True, exact: int | None = None) -> tuple[str, str, str]:
    """The hazard from tick 10; SAFE with ``bit`` by the deadline (at exactly the ``exact``-th
    sample when the detection is a count), duties 0, bridges off, and latched."""
    _configure(s, params=params)
    for c in _run_ticks(s, 0, 10):
        _need(_state(c) == RUN, f"before the hazard: {describe_command(c)}")
    k, c = _until_safe(s, 10, n, bit, **hazard)
    deadline = DEADLINE_MS[sr]
    _need(k is not None, f"no SAFE with bit {bit:#06x} within {n} ticks of the hazard: {describe_command(c)}")
    assert k is not None
    ms = float(k + 1 - 10)  # the answer to tick k is in force from k + 1
    _need(ms <= deadline, f"safe with bit {bit:#06x} after {ms:.0f} ms; the deadline is {deadline:g} ms")
    _need(exact is None or k - 10 + 1 == exact, f"bit {bit:#06x} on hazard sample #{k - 10 + 1}; "
                                                f"the detection "
                                                f"is {exact} samples in a row")
    js = range(1, s.n + 1)
    _need(all(float(c[f"duty{j}"]) == 0.0 and not int(c[f"enable{j}"]) for j in js),
          f"the safe COMMAND drives: {describe_command(c)}")
    if latched:
        last = _run_ticks(s, k + 1, 25)[-1]
        _need(_state(last) == SAFE and bool(_faults(last) & bit), f"25 good ticks after the hazard: "
                                                            f"{describe_command(last)}; the fault latches")
    return (f"SENSOR(0..9) normal, then from tick 10 {hazard}",
            f"{describe_command(c)} answering tick {k}"
            + ("; still SAFE 25 good ticks later" if latched else ""),
            f"reaction {ms:.0f} ms <= deadline {deadline:g} ms")


def _amps(i: float) -> int:
    return CENTRE + round(i / AMPS_PER_COUNT)


def check_sr1(s: Session) -> tuple[str, str, str]:
    """A potentiometer at the rail, then a current of 2.5 A (> CURRENT_MAX_A), from tick 10."""
    sent, got, ev = _sr(s, "SR-1", s.bits["POT1"], {"pot": (0, CENTRE)}, 10, exact=3)
    sent2, got2, ev2 = _sr(s, "SR-1", s.bits["CUR1"], {"cur": (_amps(2.5), CENTRE)}, 10, exact=3,
                           params={"OVERCURRENT_A": 5.0, "INTERACTION_LIMIT_NM": 100.0})
    return f"pot: {sent}; current: {sent2}", f"{got}; {got2}", f"pot {ev}; current {ev2}"


def check_sr2(s: Session) -> tuple[str, str, str]:
    """1.0 A (> OVERCURRENT_A 0.6 A) from tick 10, SR-6 off."""
    return _sr(s, "SR-2", s.bits["OVERCURRENT"], {"cur": (_amps(1.0), CENTRE)}, 230,
               params={"INTERACTION_LIMIT_NM": 100.0})


def check_sr3(s: Session) -> tuple[str, str, str]:
    """SENSOR.status DIAG1 from tick 10."""
    return _sr(s, "SR-3", s.bits["DIAG1"], {"status": 1}, 5)


def check_sr4(s: Session) -> tuple[str, str, str]:
    """SENSOR(0..9), then CLOCK(k, SENSOR_SUPPRESSED) from tick 10."""
    _configure(s)
    _run_ticks(s, 0, 10)
    hit = None
    c: dict[str, Any] = {}
    for k in range(10, 80):
        c = _cmd(s.clock(k), f"CLOCK({k}, SENSOR_SUPPRESSED)")
        if _state(c) == SAFE and _faults(c) & LINK_SILENCE:
            hit = k
            break
        _need(_state(c) == RUN, f"CLOCK({k}) during the silence: {describe_command(c)}")
    _need(hit is not None, f"no LINK_SILENCE within 70 ticks of CLOCK frames: {describe_command(c)}")
    assert hit is not None
    ms = float(hit + 1 - 10)
    _need(49.0 <= ms <= DEADLINE_MS["SR-4"], f"LINK_SILENCE after {ms:.0f} ms of CLOCK frames; "
                                             f"the timeout is "
                                             f"50 ms, the deadline {DEADLINE_MS['SR-4']:g} ms")
    return ("SENSOR(0..9), then CLOCK(k, SENSOR_SUPPRESSED) from tick 10 (link_timeout_ms 50)",
            f"{describe_command(c)} answering CLOCK({hit})",
            f"reaction {ms:.0f} ms (not before the timeout) <= deadline {DEADLINE_MS['SR-4']:g} ms")


def check_sr5(s: Session) -> tuple[str, str, str]:
    """pot1 at 41° (Q1_MAX_DEG 40) from tick 10."""
    return _sr(s, "SR-5", s.bits["JOINT_LIMIT"], {"pot": (_sensor_counts(41.0), CENTRE)}, 5)


def check_sr6(s: Session) -> tuple[str, str, str]:
    """0.5 A held with the joint still (f_hat -> -Kt I), INTERACTION_LIMIT_NM 0.1, from tick 10."""
    # 0.5 A held with the joint still: the observer's f_hat tends to -Kt I = -0.22 N.m
    return _sr(s, "SR-6", s.bits["INTERACTION"], {"cur": (_amps(0.5), CENTRE)}, 110,
               params={"INTERACTION_LIMIT_NM": 0.1})


def _bad_sensor(s: Session, k: int) -> bytes:
    return s.framed(s.cat["SENSOR"].frame_id, s.sensor_payload(k), crc=0)


def check_sr7(s: Session) -> tuple[str, str, str]:
    """SENSOR(0..9); 9, then 10, SENSOR frames with a bad CRC; one good SENSOR."""
    out = []
    for n_bad, trips in ((9, False), (10, True)):
        _configure(s)
        _run_ticks(s, 0, 10)
        k = 10 + n_bad
        a = s.exchange(*(_bad_sensor(s, j) for j in range(10, k)), s.sensor_frame(k), quiet=None)
        c = _cmd(a, f"SENSOR({k}) after {n_bad} corrupted SENSOR frames")
        safe = _state(c) == SAFE and bool(_faults(c) & BAD_FRAMES)
        _need(safe == trips and len(a.commands) == 1, f"{n_bad} bad frames in a row then SENSOR({k}): "
                                                      f"{describe_command(c)} (bad_frame_limit 10)")
        out.append(f"{n_bad} bad: {describe_command(c)}")
        ms = float(k + 1 - 10)
    _need(ms <= DEADLINE_MS["SR-7"], f"reaction {ms:.0f} ms > deadline {DEADLINE_MS['SR-7']:g} ms")
    return ("SENSOR(0..9); 9 (then 10) SENSOR frames with a bad CRC; one good SENSOR",
            "; ".join(out), f"safe at exactly the limit; reaction {ms:.0f} ms <= deadline "
                            f"{DEADLINE_MS['SR-7']:g} ms")


def check_precedence(s: Session) -> tuple[str, str, str]:
    """pot1 at the rail for 5 ticks; then DIAG1, then DIAG1 and DIAG2."""
    _configure(s)
    _run_ticks(s, 0, 10)
    cs = _run_ticks(s, 10, 5, pot=(0, CENTRE))
    bits = [_faults(c) for c in cs]
    _need(not any(b & s.bits["JOINT_LIMIT"] for b in bits),
          f"pot1 at the rail (0 counts, -150° if believed): faults {[hex(b) for b in bits]}; a rail reading "
          "is implausible (SR-1) and never a joint angle (SR-5)")
    _configure(s)
    _run_ticks(s, 0, 10)
    first = _cmd(s.tick(10, status=1), "SENSOR(10) with DIAG1")
    if s.n >= 2:
        c = _cmd(s.tick(11, status=3), "SENSOR(11) with DIAG1 and DIAG2")
        second, then = "DIAG2", "DIAG2"
    else:  # one joint, one DIAG line: the second fault is its pot at the rail (3 samples, SR-1)
        c = _run_ticks(s, 11, 3, pot=(0,), status=1)[-1]
        second, then = "POT1", "pot1 at the rail"
    _need(_state(first) == SAFE and bool(_faults(c) & s.bits["DIAG1"]) and bool(_faults(c) & s.bits[second]),
          f"DIAG1, then {then} while safe: {describe_command(first)}, then {describe_command(c)}; "
          "a fault that "
          "arises in the safe state is added to COMMAND.faults")
    return ("pot1 at the rail for 5 ticks; then DIAG1, then DIAG1 and DIAG2",
            f"faults {', '.join(hex(b) for b in bits)}; then {describe_command(c)}",
            "a rail reading never trips JOINT_LIMIT; every fault that holds is reported, also once safe")


def check_recovery(s: Session) -> tuple[str, str, str]:
    """12 bad frames then good SENSOR frames; 60 CLOCK ticks then good SENSOR frames."""
    # bad frames: the answer to the 20th good SENSOR after the burst says RUN
    _configure(s)
    _run_ticks(s, 0, 10)
    c = _cmd(s.exchange(*(_bad_sensor(s, j) for j in range(10, 22)), s.sensor_frame(22)), "SENSOR(22)")
    _need(_state(c) == SAFE, f"after 12 bad frames: {describe_command(c)}")
    good = [c, *_run_ticks(s, 23, RECOVER_FRAMES + 2)]
    states = [_state(c) for c in good]
    first_run = states.index(RUN) + 1 if RUN in states else None
    _need(first_run == RECOVER_FRAMES, f"after a burst of bad frames the first RUN answers good SENSOR "
                                       f"#{first_run} (expected #{RECOVER_FRAMES}): states {states}")
    _need(_faults(good[RECOVER_FRAMES - 1]) == 0, f"RUN with faults {_faults(good[RECOVER_FRAMES - 1]):#06x}")
    # silence: the first SENSOR after it reports it; 20 more, and the 20th says RUN
    _configure(s)
    _run_ticks(s, 0, 10)
    for k in range(10, 70):
        s.clock(k)
    c = _cmd(s.tick(70), "SENSOR(70) after 60 ms of CLOCK frames")
    _need(_state(c) == SAFE and bool(_faults(c) & LINK_SILENCE),
          f"first SENSOR after a silence: {describe_command(c)}")
    cs = _run_ticks(s, 71, RECOVER_FRAMES + 2)
    states2 = [_state(c) for c in cs]
    first_run2 = states2.index(RUN) + 1 if RUN in states2 else None
    _need(first_run2 == RECOVER_FRAMES, f"after a silence the first RUN answers good SENSOR #{first_run2} "
                                        f"after the first (expected #{RECOVER_FRAMES}): states {states2}")
    return ("12 bad frames then good SENSOR frames; 60 CLOCK ticks then good SENSOR frames",
            f"RUN at good SENSOR #{first_run} after the burst, #{first_run2} after the one that ended the "
            "silence", f"recovery after exactly {RECOVER_FRAMES} good SENSOR frames")


CHECKS: list[tuple[str, str, Callable[[Session], tuple[str, str, str]]]] = [
    ("handshake", "Handshake and version", check_handshake),
    ("lengths", "Message lengths and answer order", check_lengths),
    ("scaling", "Scaling, PID and the torque-to-duty model", check_scaling),
    ("trajectory", "The reference trajectory and the 12-bit tick", check_trajectory),
    ("crc_cobs", "CRC and COBS", check_crc_cobs),
    ("tick_echo", "Tick echo, latency and control period", check_tick_echo),
    ("duplicates", "Duplicate, older and skipped ticks", check_duplicates),
    ("bad_frames", "Bad-frame counting and resynchronisation", check_bad_frames),
    ("unknown_id", "Unknown ids", check_unknown_id),
    ("param_unknown", "CONFIG: an unknown parameter", check_param_unknown),
    ("param_range", "CONFIG: an out-of-range value", check_param_range),
    ("hello_reset", "HELLO restores the defaults", check_hello_reset),
    ("idle", "SENSOR before CONFIG", check_idle),
    ("watchdog_realtime", "The wall-clock watchdog in real time", check_watchdog_realtime),
    *[(sr, f"{SR_TITLE[sr]} (deadline {DEADLINE_MS[sr]:g} ms)", fn) for sr, fn in (
        ("SR-1", check_sr1), ("SR-2", check_sr2), ("SR-3", check_sr3), ("SR-4", check_sr4),
        ("SR-5", check_sr5), ("SR-6", check_sr6), ("SR-7", check_sr7))],
    ("precedence", "Fault precedence in one tick", check_precedence),
    ("recovery", "Recovery after silence and bad frames", check_recovery),
]
