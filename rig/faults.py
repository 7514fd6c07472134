"""One fault vocabulary, applied at the layer where the fault really happens.

Grammar (CLI ``--fault``, scenario ``[[faults]] spec``, Python ``parse_fault``)::

    TARGET:KIND[=VALUE][@SCHEDULE]
    SCHEDULE := START[-STOP][~ON/OFF]        e.g. 5s, 5s-7s, 2s-10s~100ms/300ms

A fault without a schedule is active for the whole run; with ``~ON/OFF``
it is intermittent (on for ON, off for OFF, from START). In a scenario a
fault may instead start ``when`` a condition first holds (rig/conditions.py) on
one of the signals the loop supplies live (:func:`when_signals`: q{j}, dq{j}, tau_ext{j},
current{j}, fw_state, w).

The targets are named from the device (:func:`targets`): a per-joint target is STEM{j} for
joint j = 1..N of the device's N joints (pot3 exists on a 3-joint device, not on the orthosis).

- signal, the ADC counts sent to the firmware (pot1..potN, cur1..curN): open,
  short_gnd, short_supply, stuck, offset (counts), gain (x), drift (counts/s),
  noise (counts rms), intermittent (dropout probability per tick),
  lost_resolution (bits);
- actuator, in virtual_device: bridge{j} fault (output off, DIAG asserted);
  motor{j} open (winding open), torque_loss (fraction lost); supply sag (volts);
- mechanics, in sim: joint{j} friction (x Coulomb), backlash (deg), locked;
- link, on the wire: drop (p), burst, corrupt (p), delay (ticks), jitter
  (ticks), duplicate (p), reorder (p), disconnect, babble (garbage frames/tick);
- firmware, the process: stall.

``open`` on an ADC channel reads 0 counts: the pot's wiper and the current
sensor's divider are pulled to ground when their source is gone.
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from rig.conditions import Condition, ConditionError, default_joints, joint_range, parse_duration

ADC_FULL = 4095

#: kind -> (value required?, default, lo, hi, unit)
_V = tuple[bool, float | None, float | None, float | None, str]
KINDS: dict[str, dict[str, _V]] = {
    "signal": {
        "open": (False, None, None, None, ""), "short_gnd": (False, None, None, None, ""),
        "short_supply": (False, None, None, None, ""), "stuck": (False, None, None, None, ""),
        "offset": (True, None, -4095, 4095, "counts"), "gain": (True, None, 0.0, 10.0, "x"),
        "drift": (True, None, -1e4, 1e4, "counts/s"), "noise": (True, None, 0.0, 1000.0, "counts rms"),
        "intermittent": (False, 0.5, 0.0, 1.0, "probability"),
        "lost_resolution": (True, None, 1, 11, "bits"),
    },
    "bridge": {"fault": (False, None, None, None, "")},
    "motor": {"open": (False, None, None, None, ""), "torque_loss": (False, 1.0, 0.0, 1.0, "fraction")},
    "supply": {"sag": (True, None, 0.0, 24.0, "V")},
    "joint": {"friction": (True, None, 0.0, 100.0, "x"), "backlash": (True, None, 0.0, 20.0, "deg"),
              "locked": (False, None, None, None, "")},
    "link": {"drop": (False, 1.0, 0.0, 1.0, "p"), "burst": (False, None, None, None, ""),
             "corrupt": (False, 1.0, 0.0, 1.0, "p"), "delay": (True, None, 1, 1000, "ticks"),
             "jitter": (True, None, 1, 1000, "ticks"), "duplicate": (False, 1.0, 0.0, 1.0, "p"),
             "reorder": (False, 1.0, 0.0, 1.0, "p"), "disconnect": (False, None, None, None, ""),
             "babble": (False, 1.0, 1.0, 50.0, "frames/tick")},
    "firmware": {"stall": (False, None, None, None, "")},
    # a device with a dead-man button (the exoskeleton): the operator lets go of it
    "deadman": {"release": (False, None, None, None, "")},
}
#: units the fault applies whole (ADC counts, bits, ticks, frames): 1.5 would run as 1 without a word
WHOLE_UNITS = ("counts", "bits", "ticks", "frames/tick")
#: every target, in listing order: (name or per-joint stem, layer, per joint?). A per-joint target
#: STEMj acts on joint j; pot j is ADC channel j-1 and cur j channel N+j-1 (SENSOR's order)
_TARGETS: tuple[tuple[str, str, bool], ...] = (
    ("pot", "signal", True), ("cur", "signal", True), ("bridge", "bridge", True), ("motor", "motor", True),
    ("supply", "supply", False), ("joint", "joint", True), ("link", "link", False),
    ("firmware", "firmware", False),
)
_LAYER = {name: layer for name, layer, _ in _TARGETS}
#: a target only a device with a dead-man button has (not in the listing: FaultSet.bind refuses it
#: on a device without one)
_LAYER["deadman"] = "deadman"
_PER_JOINT = {name for name, _, per_joint in _TARGETS if per_joint}
_JOINT_TARGET = re.compile(r"([a-z]+)([0-9]+)")
#: the signals a ``when`` condition may name, per joint and of the device: those the lockstep loop
#: supplies at each tick's start (rig/tickpath.py, ``live``; tests/test_faults.py ties the two together)
WHEN_JOINT_STEMS = ("q", "dq", "tau_ext", "current")
WHEN_DEVICE_SIGNALS = ("fw_state", "w")


def targets(n_joints: int | None = None) -> dict[str, tuple[str, int]]:
    """Every fault target of a device with ``n_joints`` joints (default: the default device's), in
    listing order: name -> (layer, joint index 0..N-1; 0 for a target of the whole device)."""
    n = default_joints() if n_joints is None else n_joints
    out: dict[str, tuple[str, int]] = {}
    for stem, layer, per_joint in _TARGETS:
        if per_joint:
            out.update({f"{stem}{j + 1}": (layer, j) for j in range(n)})
        else:
            out[stem] = (layer, 0)
    return out


def target_list(n_joints: int | None = None) -> str:
    """The targets' names, comma-separated (per-joint ones as ``pot1..pot7`` past three joints)."""
    n = default_joints() if n_joints is None else n_joints
    return ", ".join(joint_range(stem, n) if per_joint else stem for stem, _, per_joint in _TARGETS)


def when_signals(n_joints: int | None = None) -> tuple[str, ...]:
    """The signals a ``when`` condition may name on a device with ``n_joints`` joints."""
    n = default_joints() if n_joints is None else n_joints
    return tuple(f"{stem}{j + 1}" for stem in WHEN_JOINT_STEMS for j in range(n)) + WHEN_DEVICE_SIGNALS


def _when_list(n_joints: int) -> str:
    return ", ".join([joint_range(stem, n_joints) for stem in WHEN_JOINT_STEMS] + list(WHEN_DEVICE_SIGNALS))


def check_target(target: str, n_joints: int | None = None) -> str | None:
    """Why ``target`` is no fault target of a device with ``n_joints`` joints (one line naming
    the valid targets), or None when it is one."""
    n = default_joints() if n_joints is None else n_joints
    if target in _LAYER and target not in _PER_JOINT:
        return None
    m = _JOINT_TARGET.fullmatch(target)
    if m is not None and m.group(1) in _PER_JOINT:
        if 1 <= int(m.group(2)) <= n and not m.group(2).startswith("0"):
            return None
        joints = "1 joint" if n == 1 else f"{n} joints"
        return f"unknown target {target!r}: the device has {joints}; its targets are {target_list(n)}"
    return f"unknown target {target!r}; known: {target_list(n)}"


def torque_refusal(f: Fault, n_joints: int) -> str | None:
    """Why fault ``f`` has no target on a torque-class device (the exoskeleton: pots on a bipolar
    A/D, drives in torque mode, no current sensor, H-bridge or DC motor), or None when it has."""
    if (f.layer == "signal" and f.target.startswith("pot")) or f.layer in ("link", "firmware", "deadman") \
            or (f.layer == "joint" and f.kind == "locked"):
        return None
    return (f"{f.target}:{f.kind} is a fault of the pwm class's hardware (current sensor, H-bridge, DC "
            f"motor, supply, gearbox friction); {torque_targets(n_joints)}")


def torque_targets(n_joints: int) -> str:
    """What a torque-class device of ``n_joints`` joints takes, for a message."""
    return (f"a torque-class device takes {joint_range('pot', n_joints)}, "
            f"{joint_range('joint', n_joints)}:locked, deadman, link, firmware")


def device_refusal(f: Fault, n_joints: int, torque: bool, deadman: bool) -> str | None:
    """Why fault ``f`` does not fit a device of ``n_joints`` joints (``torque``: of the torque class;
    ``deadman``: with a dead-man button), one line, or None when it fits. The scenario's loader
    (rig/scenario.py check_fault, from the profile) and :meth:`FaultSet.bind` (from the device
    built) both ask it, so that a fault the device cannot take is refused before the run."""
    why = check_target(f.target, n_joints)
    if why is None and torque:
        why = torque_refusal(f, n_joints)
    if why is None and f.layer == "deadman" and not deadman:
        why = "deadman: this device has no dead-man button (a profile's [deadman])"
    when = f.schedule.when
    if why is None and when is not None and when.signal not in when_signals(n_joints):
        why = (f"when `{when.text}` names {when.signal!r}, which this device's loop does not supply; a "
               f"condition may name {_when_list(n_joints)}")
    if why is None and when is not None and torque and when.signal.startswith("current"):
        why = (f"when `{when.text}` names {when.signal!r}: a torque-class device has no current sensor "
               f"(its {when.signal} is 0 at every tick); a condition may name "
               + ", ".join([joint_range(s, n_joints) for s in WHEN_JOINT_STEMS if s != "current"]
                           + list(WHEN_DEVICE_SIGNALS)))
    return why


#: the targets of the default device (listing order); a device of another joint count: targets(n)
TARGETS = targets()
#: the ``when`` signals of the default device; another device: when_signals(n)
WHEN_SIGNALS = when_signals()
GRAMMAR = "TARGET:KIND[=VALUE][@START[-STOP][~ON/OFF]], e.g. pot1:open@5s or link:drop=0.2@2s-4s"
#: CLOCK.reason (the catalogue's value table)
CLOCK_SUPPRESSED, CLOCK_LINK_DOWN, CLOCK_RESYNC = 1, 2, 3


class FaultError(ValueError):
    """A fault that does not fit the vocabulary; the message names what is wrong."""


@dataclass(frozen=True)
class Schedule:
    start: float = 0.0
    stop: float | None = None
    on: float | None = None
    off: float | None = None
    when: Condition | None = None

    def active(self, t: float, triggered_at: float | None) -> bool:
        start = self.start
        if self.when is not None:
            if triggered_at is None:
                return False
            start = triggered_at
        if t < start or (self.stop is not None and t >= self.stop):
            return False
        if self.on is not None and self.off is not None:
            return (t - start) % (self.on + self.off) < self.on
        return True


@dataclass(frozen=True)
class Fault:
    target: str
    kind: str
    value: float | None
    schedule: Schedule
    spec: str
    #: a fault that may never become active without failing the run (scenario ``optional = true``)
    optional: bool = False

    @cached_property
    def layer(self) -> str:
        m = _JOINT_TARGET.fullmatch(self.target)
        return _LAYER[m.group(1) if m is not None and m.group(1) in _PER_JOINT else self.target]

    @cached_property
    def index(self) -> int:
        """The joint the fault acts on, 0-based (0 for a target of the whole device)."""
        m = _JOINT_TARGET.fullmatch(self.target)
        return int(m.group(2)) - 1 if m is not None and m.group(1) in _PER_JOINT else 0

    def channel(self, n_joints: int) -> int:
        """The ADC channel of a signal fault on a device with ``n_joints`` joints: pot j is j-1,
        cur j is N+j-1 (SENSOR's adc_pot1..adc_potN, adc_cur1..adc_curN)."""
        return self.index + (n_joints if self.target.startswith("cur") else 0)


_SPEC = re.compile(r"^\s*([a-z0-9]+)\s*:\s*([a-z_]+)\s*(?:=\s*([-+0-9.eE]+))?\s*(?:@\s*(.+?))?\s*$")


def parse_schedule(text: str) -> Schedule:
    m = re.fullmatch(r"\s*([^-~]+?)\s*(?:-\s*([^~]+?))?\s*(?:~\s*([^/]+?)\s*/\s*(.+?))?\s*", text)
    if not m:
        raise FaultError(f"schedule {text!r}: expected START[-STOP][~ON/OFF], e.g. 5s-7s~100ms/300ms")
    try:
        start = parse_duration(m.group(1), "fault start", finite=False)
        stop = parse_duration(m.group(2), "fault stop", finite=False) if m.group(2) else None
        on = parse_duration(m.group(3), "intermittent on-time", finite=False) if m.group(3) else None
        off = parse_duration(m.group(4), "intermittent off-time", finite=False) if m.group(4) else None
    except ConditionError as err:
        raise FaultError(str(err)) from None
    if stop is not None and stop <= start:
        raise FaultError(f"schedule {text!r}: stop {stop:g} s is not after start {start:g} s")
    if on is not None and (on <= 0 or off is None or off <= 0):
        raise FaultError(f"schedule {text!r}: on and off times must both be > 0")
    return Schedule(start, stop, on, off)


def parse_fault(spec: str, when: Condition | None = None, optional: bool = False,
                n_joints: int | None = None) -> Fault:
    """Parse ``TARGET:KIND[=VALUE][@SCHEDULE]`` for a device with ``n_joints`` joints (default: the
    default device's); FaultError says what does not fit.

    A run fails when one of its faults never became active, unless it is ``optional``."""
    m = _SPEC.match(spec)
    if not m:
        raise FaultError(f"fault {spec!r}: expected {GRAMMAR}")
    target, kind, raw, sched = m.groups()
    n = default_joints() if n_joints is None else n_joints
    why = check_target(target, n)
    if why is not None:
        raise FaultError(f"fault {spec!r}: {why}")
    layer = Fault(target, kind, None, Schedule(), spec).layer
    kinds = KINDS[layer]
    if kind not in kinds:
        raise FaultError(f"fault {spec!r}: {target} has no fault {kind!r}; it has: {', '.join(kinds)}")
    required, default, lo, hi, unit = kinds[kind]
    if raw is None:
        if required:
            raise FaultError(f"fault {spec!r}: {kind} needs a value ({unit}), e.g. {target}:{kind}=1")
        value = default
    else:
        if lo is None:
            raise FaultError(f"fault {spec!r}: {kind} takes no value")
        try:
            value = float(raw)
        except ValueError:
            raise FaultError(f"fault {spec!r}: {raw!r} is not a number; expected e.g. "
                             f"{target}:{kind}={hi if hi is not None else 1:g}") from None
        if not (lo <= value <= (hi if hi is not None else math.inf)):
            raise FaultError(f"fault {spec!r}: {kind} must be within {lo}..{hi} {unit}, got {value:g}")
        if unit in WHOLE_UNITS and not value.is_integer():
            raise FaultError(f"fault {spec!r}: {kind} is a whole number of {unit}, got {value:g}")
    schedule = parse_schedule(sched) if sched else Schedule()
    if when is not None and sched:
        raise FaultError(f"fault {spec!r}: a fault that starts when a condition holds takes no @schedule "
                         f"(the condition replaces its start); write {target}:{kind}"
                         f"{'=' + raw if raw is not None else ''} with when = `{when.text}`")
    if when is not None:
        if when.signal not in when_signals(n):
            raise FaultError(f"fault {spec!r}: when `{when.text}` names {when.signal!r}, which the loop does "
                             f"not supply while it runs, so it would never trigger; a condition may name "
                             f"{_when_list(n)} (a time is a schedule: @2s)")
        schedule = Schedule(schedule.start, schedule.stop, schedule.on, schedule.off, when)
    return Fault(target, kind, value, schedule, spec.strip(), optional)


def _serial_garbage(rng: Any) -> bytes:
    return bytes(rng.integers(1, 256, size=8, dtype=np.uint8)) + b"\x00"


def can_babble(rng: Any) -> bytes:
    """A babbling high-priority node on CAN: id 0x001 frames with random data (they win
    arbitration over every catalogue message and take bus time; receivers filter them)."""
    return f"t0018{bytes(rng.integers(0, 256, size=8, dtype=np.uint8)).hex().upper()}\r".encode()


class FaultSet:
    """The faults of a run, applied tick by tick (seeded, deterministic).

    The lockstep loop calls ``begin_tick`` once per tick with the live signals
    (for condition triggers), then ``adc`` on the counts it is about to send,
    ``link`` on the frame it is about to write; the actuator and mechanics
    faults act on the device and plant objects directly at their edges.
    """

    def __init__(self, faults: Sequence[Fault], seed: int) -> None:
        self.faults = list(faults)
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0xFA17]))
        self.active = [False] * len(self.faults)
        self.onset: list[float | None] = [None] * len(self.faults)  # first activation (s)
        self.triggered: list[float | None] = [None] * len(self.faults)  # 'when' condition time
        self._stuck: dict[int, int] = {}
        self._queue: deque[tuple[int, int, bytes]] = deque()  # (release tick, sensor tick, frame)
        self._held: tuple[int, bytes] | None = None
        self._last_release = 0
        self.device: Any = None
        self.plant: Any = None
        self.proc: Any = None
        self.gears: list[Any] = []
        self._channels: dict[int, int] = {}
        #: what a babbling device puts on the wire, given the rng (the link decides:
        #: garbage bytes on serial, high-priority frames on CAN)
        self.babble_unit: Callable[[Any], bytes] = _serial_garbage
        #: ticks a babbling node holds our SENSOR back (CAN: it wins arbitration, and a
        #: tick holds bitrate / tick rate bits); 0 on serial
        self.babble_delay: Callable[[int], int] = lambda n: 0
        #: CLOCK(k) with a reason (CLOCK_SUPPRESSED, CLOCK_LINK_DOWN, CLOCK_RESYNC), framed for the
        #: link: set by the loop
        self.clock_frame: Callable[[int, int], bytes] = lambda k, reason: b""
        #: lockstep: the rig is the board's timer, so a cut link still carries CLOCK(LINK_DOWN)
        #: every tick; real time: a cut link carries nothing, and CLOCK(RESYNC) re-anchors the
        #: firmware's clock when it is back (docs/protocol.md)
        self.lockstep = True
        self._down = False
        #: why a fault that became active did not take effect (index -> reason)
        self.failed: dict[int, str] = {}
        #: (fault index, tick) of an active firmware stall: its firmware must fall silent
        self.stall: tuple[int, int] | None = None

    def __bool__(self) -> bool:
        return bool(self.faults)

    def bind(self, device: Any, plant: Any, proc: Any) -> None:
        """The run's device, plant and firmware process; FaultError, one line, for a fault whose
        target or ``when`` signal the device does not have (pot3 on a 2-joint device)."""
        torque = not hasattr(device, "joints")  # a torque-class device (virtual_device.TorqueDevice)
        n = device.n if torque else len(device.joints)
        for i, f in enumerate(self.faults):
            why = device_refusal(f, n, torque, getattr(device, "deadman", None) is not None)
            if why is not None:
                raise FaultError(f"fault {i} `{f.spec}`: {why}")
        self.device, self.plant, self.proc = device, plant, proc
        #: the ADC channel of each signal fault (index -> channel)
        self._channels = {i: f.channel(n) for i, f in enumerate(self.faults) if f.layer == "signal"}

    # -- per tick -----------------------------------------------------------------
    def begin_tick(self, k: int, t: float, live: Callable[[], dict[str, float]] | None) -> None:
        self._tick = k
        values: dict[str, float] | None = None
        for i, f in enumerate(self.faults):
            w = f.schedule.when
            if w is not None and self.triggered[i] is None:
                if values is None:
                    values = live() if live is not None else {}
                if w.signal in values and bool(w.evaluate(values)):
                    self.triggered[i] = t
            on = f.schedule.active(t, self.triggered[i])
            if on != self.active[i]:
                self.active[i] = on
                if on and self.onset[i] is None:
                    self.onset[i] = t
                self._edge(i, f, on)

    def _edge(self, i: int, f: Fault, on: bool) -> None:
        j = f.index
        if f.layer == "signal" and f.kind == "stuck":
            self._stuck.pop(i, None)
        elif f.layer == "bridge":
            self.device.joints[j].bridge.fault = on
        elif f.layer == "motor":
            m = self.device.joints[j].motor
            if f.kind == "open":
                m.open_circuit = on
            else:
                m.torque_scale = 1.0 - (f.value or 0.0) if on else 1.0
        elif f.layer == "supply":
            for hw in self.device.joints:
                hw.bridge.supply = f.value if on else hw.bridge.params.supply
        elif f.layer == "joint":
            if f.kind == "friction":
                self.plant.set_friction_scale(j, f.value if on else 1.0)
            elif f.kind == "locked":
                self.plant.set_locked(j, on)
            else:
                self.plant.set_backlash(j, math.radians(f.value or 0.0) if on else 0.0)
        elif f.layer == "deadman":
            self.device.set_deadman(not on)
        elif f.layer == "firmware":
            if self.proc is None:
                if on:
                    self.failed.setdefault(i, "there is no firmware process to stall (a board behind a "
                                              "link cannot be stopped by the rig)")
            elif on:
                if self.proc.suspend() is False:  # the process group did not stop
                    self.failed.setdefault(i, "SIGSTOP did not stop every process of the firmware's group")
                self.stall = (i, getattr(self, "_tick", 0))
            else:
                self.proc.resume()
                self.stall = None

    def answered_while_stalled(self, tick: int) -> None:
        """The loop got an answer for ``tick`` during a stall: if the stall began at least two
        ticks before (answers already on the wire excepted), the firmware did not go silent."""
        assert self.stall is not None
        i, k0 = self.stall
        if tick >= k0 + 2:
            self.failed.setdefault(i, f"the firmware kept answering after SIGSTOP (tick {tick}): the "
                                      "stall did not stop it")

    def not_applied(self, t_end: float) -> list[tuple[int, str]]:
        """(index, reason) of every fault that did not happen as asked: never active (unless
        optional), or active without effect. ``t_end`` is when the run ended (s)."""
        out = []
        for i, f in enumerate(self.faults):
            if i in self.failed:
                out.append((i, f"fault {i} `{f.spec}` was not applied: {self.failed[i]}"))
            elif self.onset[i] is None and not f.optional:
                sch = f.schedule
                if sch.when is not None and self.triggered[i] is None:
                    why = f"its condition `{sch.when.text}` never held"
                elif sch.start >= t_end:
                    why = f"it starts at {sch.start:g} s and the run ends at {t_end:g} s"
                else:
                    why = "it was never active"
                out.append((i, f"fault {i} `{f.spec}` never became active: {why}"))
        return out

    def adc(self, k: int, t: float, adc: tuple[int, ...]) -> tuple[int, ...]:
        """The ADC counts (pot1..potN, cur1..curN) with the active signal faults applied."""
        out = list(adc)
        for i, f in enumerate(self.faults):
            if not self.active[i] or f.layer != "signal":
                continue
            c = self._channels.get(i)
            if c is None:  # not bound to a device: the counts say its joint count (N pots, N currents)
                c = self._channels[i] = f.channel(len(out) // 2)
            v = out[c]
            kind = f.kind
            if kind in ("open", "short_gnd"):
                v = 0
            elif kind == "short_supply":
                v = ADC_FULL
            elif kind == "stuck":
                v = self._stuck.setdefault(i, v)
            elif kind == "offset":
                v = v + round(f.value or 0.0)
            elif kind == "gain":
                v = round(2048 + (v - 2048) * (f.value or 1.0))
            elif kind == "drift":
                v = v + round((f.value or 0.0) * (t - (self.onset[i] or t)))
            elif kind == "noise":
                v = v + round(self.rng.normal(0.0, f.value or 0.0))
            elif kind == "intermittent":
                if self.rng.random() < (f.value or 0.0):
                    v = 0
            elif kind == "lost_resolution":
                bits = int(f.value or 0)
                v = (v >> bits) << bits
            out[c] = 0 if v < 0 else (ADC_FULL if v > ADC_FULL else v)
        return tuple(out)

    def link(self, k: int, sensor: bytes) -> tuple[bytes, int | None, bool]:
        """What goes on the wire at tick k: (bytes, tick whose answer is owed or None,
        SENSOR delivered). A lost SENSOR is replaced by CLOCK(k) (``clock_frame``)."""
        frame, delivered = sensor, True
        expect: int | None = k
        kinds = {f.kind: f for i, f in enumerate(self.faults) if self.active[i] and f.layer == "link"}
        rng = self.rng
        if "disconnect" in kinds:
            self._down = True
            if self.lockstep:  # the board's timer runs on: only time reaches the firmware
                return self.clock_frame(k, CLOCK_LINK_DOWN), k, False
            return b"", None, False
        if self._down:
            self._down = False
            if not self.lockstep:  # the link is back: re-anchor the firmware's clock first
                sensor = self.clock_frame(k, CLOCK_RESYNC) + sensor
                frame = sensor
        if "burst" in kinds or ("drop" in kinds and rng.random() < (kinds["drop"].value or 0.0)):
            frame, delivered = self.clock_frame(k, CLOCK_SUPPRESSED), False
        if "corrupt" in kinds and rng.random() < (kinds["corrupt"].value or 0.0):
            bad = bytearray(frame)
            pos = int(rng.integers(0, max(1, len(bad) - 1)))
            bad[pos] ^= int(rng.integers(1, 256))
            frame, expect = bytes(bad), None
        delay = self.babble_delay(int(kinds["babble"].value or 1)) if "babble" in kinds else 0
        if "delay" in kinds:
            delay = max(delay, int(kinds["delay"].value or 0))
        elif "jitter" in kinds:
            delay = max(delay, int(rng.integers(0, int(kinds["jitter"].value or 0) + 1)))
        if delay or self._queue:
            release = max(k + delay, self._last_release)
            self._last_release = release
            self._queue.append((release, expect if expect is not None else -1, frame))
            frame, expect = b"", None
            while self._queue and self._queue[0][0] <= k:
                _, tick, fr = self._queue.popleft()
                frame += fr
                expect = tick if tick >= 0 else None
        p_reorder = (kinds["reorder"].value or 0.0) if "reorder" in kinds else 0.0
        if self._held is None and frame and p_reorder and rng.random() < p_reorder:
            self._held = (expect if expect is not None else -1, frame)
            return b"", None, delivered
        if self._held is not None and frame:
            frame = frame + self._held[1]  # the older frame arrives after the newer one: stale
            self._held = None
        if "duplicate" in kinds and frame and rng.random() < (kinds["duplicate"].value or 0.0):
            frame = frame + frame
        if "babble" in kinds:
            n = int(kinds["babble"].value or 1)
            frame = b"".join(self.babble_unit(rng) for _ in range(n)) + frame
        return frame, expect, delivered

    def describe(self) -> list[dict[str, Any]]:
        return [{"spec": f.spec, "layer": f.layer, "onset_s": self.onset[i], "optional": f.optional,
                 "applied": self.onset[i] is not None and i not in self.failed,
                 "not_applied_reason": self.failed.get(i)}
                for i, f in enumerate(self.faults)]
