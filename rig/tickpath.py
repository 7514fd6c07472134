"""The tick path both loops share: lockstep (rig/lockstep.py) and real time (rig/realtime.py).

A tick, in either mode: **sense** (the device samples the plant, sensor faults
apply, SENSOR(k) is encoded), the **exchange** with the firmware (the one part
the modes do differently: lockstep awaits COMMAND(k), real time applies what
has arrived by the tick), **actuate** (the command in force drives the
H-bridges and motors), the plant steps, and the tick is **recorded**.

The firmware's answers reach the record through the catalogue
(firmware_link/catalogue.dbc, or the one generated for the device's joint
count): every signal of a firmware message with a ``TickField`` attribute
names the record field it feeds (rig/recorder.py ``tick_fields(n)``, the
record laid out for the device's N joints), ``"q_d[0]"`` for element 0 of
``q_d``, ``"w"`` for a scalar field; ``TickDefault`` is its value before the
first message (0 unless given). The value is the signal's physical one in SI
units (a ``deg`` signal is recorded in rad); an integer field takes the raw
integer. The decoders that write them are compiled from that layout when the
path is built (the technique of firmware_link/catalogue.py's codecs:
straight-line code, no per-signal loop on the 1 kHz path). COMMAND's signals
apply when the command does (the loop decides when: lockstep after the
latency, real time the newest on arrival); a telemetry message's signals
apply as it is read, and its ``tick`` signal, if it has one, goes to the
protocol monitor.

The joint count is the device's (``len(device.joints)``): the recorder, the
catalogue and the device must agree on it, or the path refuses in one line.

Recording a new telemetry signal is therefore an edit of the DBC (the signal,
its ``TickField``) and ``make -C firmware gen`` for the firmware that sends
it, plus a line of rig/recorder.py's field template when the signal feeds a
new column. The path refuses, with one line naming the signal or field, a
catalogue and a record that disagree.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from typing import Any

from firmware_link.catalogue import CODEC_NAMESPACE, Catalogue, MessageCodec, SignalLayout, raw_expression
from firmware_link.links import Link
from rig.errors import RigError
from rig.estimator import OnlineEstimator
from rig.faults import FaultSet
from rig.protocol_monitor import ProtocolMonitor
from rig.recorder import Recorder, TickLayout, tick_layout
from rig.trajectory import SigmoidTrajectory
from sim import Plant
from virtual_device import VirtualDevice
from virtual_device.torque_device import TorqueDevice

RAD2DEG = 57.29577951308232
DEG2RAD = 0.017453292519943295
#: wire units the record keeps in SI, and the factor
TO_SI = {"deg": DEG2RAD}
#: the message that carries the command (the loops check its tick_echo)
COMMAND = "COMMAND"
#: record fields the rig fills itself -> the argument of :meth:`TickPath.record` they come from;
#: fields that share an argument take its elements in the record's field order
RIG_SOURCES = {
    "tick": "k", "t": "t", "q": "q", "dq": "dq", "q_ref": "r", "tau_motor": "tau", "tau_ext": "te",
    "tau_friction": "tf", "ee": "ee", "current": "i", "voltage": "v", "adc": "adc",
    "sensor_sent": "sent", "diag": "diag", "est_tau": "est", "est_sigma": "est",
    "link_tx_frames": "link", "link_rx_frames": "link", "link_bad_frames": "link", "link_drops": "link",
}
#: the arguments of :attr:`Answers.record`: every RIG_SOURCES name
ASSEMBLE_ARGS = "k, q, dq, r, tau, te, tf, ee, i, v, adc, sent, diag, est, link"
#: the record field the path itself feeds from the answer: the tick the command in force answers
CMD_TICK = "cmd_tick"
_TARGET = re.compile(r"([A-Za-z_]\w*)(?:\[(\d+)\])?")


class TickPathError(RigError, ValueError):
    """The catalogue's TickField attributes and the tick record disagree."""


_DUTY = re.compile(r"(?:duty|dac)([1-9][0-9]*)")


def catalogue_joints(cat: Catalogue) -> int:
    """The joint count a catalogue is for: its COMMAND's duty1..dutyN (one duty per joint; a
    torque joint's is its dac{j})."""
    found = sorted(int(m.group(1)) for s in cat[COMMAND].signals if (m := _DUTY.fullmatch(s.name)))
    if not found or found != list(range(1, len(found) + 1)):
        raise TickPathError(f"catalogue: COMMAND has duties {[f'duty{j}' for j in found]}; expected "
                            "duty1 .. dutyN, one per joint")
    return len(found)


def _float_literal(x: float) -> str:
    return repr(float(x))  # repr round-trips: the compiled constant is this float exactly


class AnswerLayout:
    """Where each firmware signal goes in the record: the firmware-fed fields' slots.

    ``slots[field]`` is the index of the field's first element in :attr:`TickPath.fw` (the
    firmware-fed part of the record, in the record's field order), ``routes[message]`` the
    (signal index, slot, factor, offset, integer) of each signal that feeds the record.
    ``fields`` is the record's layout, (name, ROS 1 type, count) in wire order: by default that
    of the catalogue's joint count (its COMMAND's duty1..dutyN), ``tick_layout(N)``.
    """

    def __init__(self, cat: Catalogue,
                 fields: Sequence[tuple[str, str, int]] | TickLayout | None = None) -> None:
        if isinstance(fields, TickLayout):
            lay = fields
        else:
            lay = tick_layout(catalogue_joints(cat)) if fields is None else TickLayout(list(fields))
        self.fields = fields = lay.fields
        #: the fields that are arrays in the record (every per-joint field, also of a 1-joint device)
        self.arrays = arrays = lay.arrays
        kinds = {name: (t, n) for name, t, n in fields}
        fed: dict[tuple[str, int], str] = {}  # (field, element) -> "MESSAGE.signal"
        found: list[tuple[MessageCodec, int, SignalLayout, str, int]] = []
        for codec in cat.by_name.values():
            for i, s in enumerate(codec.signals):
                if not s.tick_field:
                    continue
                where = f"{codec.name}.{s.name}"
                if "FW" not in cat.senders.get(codec.name, ()):
                    raise TickPathError(f"catalogue: {where}: TickField {s.tick_field!r} on a message "
                                        "the firmware does not send; remove the attribute")
                m = _TARGET.fullmatch(s.tick_field)
                if m is None or m.group(1) not in kinds or m.group(1) in (*RIG_SOURCES, CMD_TICK):
                    raise TickPathError(
                        f"catalogue: {where}: TickField {s.tick_field!r} is not a firmware-fed field of the "
                        "tick record; name one of rig/recorder.py tick_fields (or add it to its template)")
                field, element = m.group(1), int(m.group(2) or 0)
                count = kinds[field][1]
                if field in arrays and (m.group(2) is None or element >= count):
                    raise TickPathError(f"catalogue: {where}: TickField {s.tick_field!r}: the record's "
                                        f"{field} has {count} elements; write {field}[0] .. "
                                        f"{field}[{count - 1}]")
                if field not in arrays and m.group(2) is not None:
                    raise TickPathError(f"catalogue: {where}: TickField {s.tick_field!r}: {field} is a "
                                        f"scalar; write {field!r}")
                if (field, element) in fed:
                    raise TickPathError(f"catalogue: {where}: TickField {s.tick_field!r} is fed already by "
                                        f"{fed[field, element]}; one signal per record element")
                fed[field, element] = where
                found.append((codec, i, s, field, element))
        fed_fields = {f for f, _ in fed} | {CMD_TICK}
        self.slots: dict[str, int] = {}
        self.defaults: list[float] = []
        for name, t, n in fields:
            if name in RIG_SOURCES:
                continue
            if name not in fed_fields:
                raise TickPathError(f"tick record field {name!r} is fed by nobody: give a catalogue signal "
                                    f"the attribute TickField \"{name}\" (firmware_link/catalogue.dbc)")
            missing = [e for e in range(n) if name != CMD_TICK and (name, e) not in fed]
            if missing:
                raise TickPathError(f"tick record field {name}[{missing[0]}] is fed by no catalogue signal; "
                                    f"give one the attribute TickField \"{name}[{missing[0]}]\"")
            self.slots[name] = len(self.defaults)
            zero: float = 0.0 if t == "float64" else 0
            self.defaults.extend([-1 if name == CMD_TICK else zero] * n)
        self.routes: dict[str, list[tuple[int, int, float, float, bool]]] = {}
        for codec, i, s, field, element in found:
            integer = kinds[field][0] != "float64"
            factor = TO_SI.get(s.unit, 1.0)
            where = f"{codec.name}.{s.name}"
            if integer and (s.is_float or s.scale != 1.0 or s.offset != 0.0 or factor != 1.0):
                raise TickPathError(f"catalogue: {where}: the record's {field} is an integer, the signal is "
                                    "not (scale 1, offset 0, integer); feed a float64 field")
            slot = self.slots[field] + element
            self.defaults[slot] = int(s.tick_default) if integer else s.tick_default * factor
            self.routes.setdefault(codec.name, []).append((i, slot, s.scale * factor, s.offset * factor,
                                                           integer))

    def store_source(self, codec: MessageCodec, fn: str, from_tuple: bool) -> str:
        """Source of ``fn``: writes the message's routed signals into ``fw``. From the payload
        (``fn(payload)``, returns the message's ``tick`` signal or None) or from a decoded tuple
        (``fn(c, answered)``, which also sets cmd_tick to ``answered``)."""
        lines = [f"def {fn}(c, answered):" if from_tuple else f"def {fn}(payload):"]
        if not from_tuple:
            lines.append("    a = _from_bytes(payload, 'little')")
        for i, slot, scale, offset, integer in self.routes.get(codec.name, []):
            raw = f"c[{i}]" if from_tuple else raw_expression(codec.signals[i])
            if integer:
                value = raw
            elif offset:
                value = f"{raw} * {_float_literal(scale)} + {_float_literal(offset)}"
            else:
                value = f"{raw} * {_float_literal(scale)}"
            lines.append(f"    fw[{slot}] = {value}")
        if from_tuple:
            lines.append(f"    fw[{self.slots[CMD_TICK]}] = answered")
        else:
            tick = codec.index.get("tick")
            lines.append(f"    return {raw_expression(codec.signals[tick]) if tick is not None else 'None'}")
        return "\n".join(lines) + "\n"

    def record_source(self, rate: int, args: str = ASSEMBLE_ARGS, prelude: Sequence[str] = ()) -> str:
        """Source of ``record(args)``: the tick's values in the record's field order, to ``rec_tick``.
        ``prelude`` are statements that set the RIG_SOURCES names ``args`` lack."""
        # an argument that feeds one scalar field is a scalar, else a sequence (also one that feeds
        # a per-joint field of a 1-joint device: an array of one)
        feeds: dict[str, list[str]] = {}
        for name, _, _ in self.fields:
            if name in RIG_SOURCES:
                feeds.setdefault(RIG_SOURCES[name], []).append(name)
        scalar = {arg: len(names) == 1 and names[0] not in self.arrays for arg, names in feeds.items()}
        used: dict[str, int] = {}
        items = []
        for name, _, n in self.fields:
            if name == "tick":
                items.append("k")
            elif name == "t":
                items.append("k * dt")
            elif name in RIG_SOURCES:
                arg = RIG_SOURCES[name]
                first = used.get(arg, 0)
                used[arg] = first + n
                items.extend([arg] if scalar[arg] else [f"{arg}[{first + e}]" for e in range(n)])
            else:
                items.extend(f"fw[{self.slots[name] + e}]" for e in range(n))
        return (f"def record({args}):\n" + "".join(f"    {line}\n" for line in prelude)
                + f"    rec_tick(k * 1000000000 // {rate}, ({', '.join(items)}))\n")


class Answers:
    """The firmware-fed part of the tick record, and the record itself, compiled from the catalogue.

    ``fw`` holds the firmware-fed fields as the answers so far leave them; ``telemetry`` maps
    each telemetry message's id to its store (payload -> the message's tick signal or None);
    ``decode_command`` decodes a COMMAND to raw values and ``apply_command(c, answered)`` puts
    it in force; ``record(k, q, dq, r, tau, te, tf, ee, i, v, adc, sent, diag, est, link)``
    hands one tick to ``rec_tick`` (Recorder.tick) in the record's layout.
    """

    def __init__(self, cat: Catalogue, rec_tick: Callable[[int, tuple[Any, ...]], None], tick_rate_hz: int,
                 fields: Sequence[tuple[str, str, int]] | TickLayout | None = None) -> None:
        layout = AnswerLayout(cat, fields)
        self.layout = layout
        self.fw: list[Any] = list(layout.defaults)
        self.dt = 1.0 / tick_rate_hz
        ns: dict[str, Any] = dict(CODEC_NAMESPACE, fw=self.fw, rec_tick=rec_tick, dt=self.dt)
        cmd = cat[COMMAND]
        telem = [c for name, c in cat.by_name.items() if name != COMMAND and name in layout.routes]
        exec("".join([layout.store_source(cmd, "apply_command", from_tuple=True),
                      layout.record_source(tick_rate_hz)]
                     + [layout.store_source(c, f"store_{c.name}", from_tuple=False) for c in telem]), ns)
        self.command_id = cmd.frame_id
        self.decode_command = cmd.decode
        self.apply_command: Callable[[tuple[float, ...], int], None] = ns["apply_command"]
        self.telemetry: dict[int, Callable[[bytes], int | None]] = {
            c.frame_id: ns[f"store_{c.name}"] for c in telem}
        self.record: Callable[..., None] = ns["record"]

    def value(self, field: str, element: int = 0) -> Any:
        """The firmware-fed record field's current value."""
        return self.fw[self.layout.slots[field] + element]


class TickPath(Answers):
    """The parts of a tick both loops run, bound for the hot loop (take them as locals):
    :class:`Answers` (its ``record`` takes the plant's side itself), and ``sense``,
    ``sensor_frame``, ``actuate``, ``live``;
    ``monitor`` checks what the firmware sends (``monitor``, or a lenient one of its own).

    ``lockstep`` says how a link fault treats a silent tick (rig/faults.py): lockstep sends
    CLOCK(k) in place of a suppressed SENSOR, real time sends nothing."""

    def __init__(self, link: Link, *, device: VirtualDevice | TorqueDevice, plant: Plant,
                 traj: SigmoidTrajectory, rec: Recorder, tick_rate_hz: int, period: int,
                 estimator: OnlineEstimator | None,
                 faults: FaultSet | None, monitor: ProtocolMonitor | None, lockstep: bool) -> None:
        cat = link.catalogue
        torque = isinstance(device, TorqueDevice)
        n = device.n if isinstance(device, TorqueDevice) else len(device.joints)
        if rec.n_joints != n:
            raise TickPathError(f"the device has {n} joints, the recorder's tick record {rec.n_joints}; "
                                f"make the Recorder with n_joints={n}")
        cat_n = catalogue_joints(cat)
        if cat_n != n:
            raise TickPathError(f"the device has {n} joints, the catalogue's COMMAND {cat_n} duties; use "
                                f"the catalogue for {n} joints")
        super().__init__(cat, rec.tick, tick_rate_hz, rec.layout)
        layout = self.layout
        dt = self.dt
        self.monitor = monitor if monitor is not None else ProtocolMonitor(cat, period, 0, strict_ticks=False)
        link_encode = link.encode
        sensor, clock = cat["SENSOR"], cat["CLOCK"]
        sensor_id, sensor_enc = sensor.frame_id, sensor.encode
        clock_id, clock_enc = clock.frame_id, clock.encode
        link_faults = faults is not None and any(f.layer == "link" for f in faults.faults)
        if faults is not None:
            faults.lockstep = lockstep
            faults.clock_frame = lambda k, reason: link_encode(clock_id, clock_enc(k & 0xFFF, reason, k))

        def sensor_frame(k: int, diag: int, adc: tuple[int, ...]) -> tuple[bytes, int | None, bool]:
            """SENSOR(k) framed for the link, link faults applied: (the bytes to send, possibly
            none or a CLOCK; the tick whose answer is owed or None; whether SENSOR was delivered)."""
            frame = link_encode(sensor_id, sensor_enc(k & 0xFFF, diag, *adc))
            if link_faults:
                return faults.link(k, frame)  # type: ignore[union-attr]
            return frame, k, True

        self.sensor_frame = sensor_frame
        joints = [] if isinstance(device, TorqueDevice) else device.joints
        command = "dac" if torque else "duty"
        duties = {f: c for f, _, c in layout.fields}.get(command)
        if n != duties:
            raise TickPathError(f"the device has {n} joints, the tick record {duties} {command} elements; "
                                f"make the Recorder with the device's layout")
        # straight-line code over the joints, compiled for this device (as the answers' stores are)
        duty0, enable0 = layout.slots[command], layout.slots["enable"]
        js = range(n)
        ns: dict[str, Any] = {"fw": self.fw, "plant_step": plant.step}
        for j, joint in enumerate(joints):
            ns[f"motor{j}"], ns[f"step{j}"] = joint.motor, joint.motor.step
            ns[f"output{j}"] = joint.bridge.output
        ns["plant"], ns["sample"], ns["status_bits"], ns["faults"], ns["dt"] = (
            plant, device.sample, device.status_bits, faults, dt)
        currents = f"({''.join(f'motor{j}.current, ' for j in js)})" if not torque else f"{(0.0,) * n!r}"
        # the fault set is fixed for the run: its test is taken once, here
        sense_body = ("    t = k * dt\n"
                      "    faults.begin_tick(k, t, live)\n"
                      "    q = plant.q\n"
                      f"    return q, plant.dq, {currents}, faults.adc(k, t, sample(q)), status_bits()\n"
                      if faults else
                      "    q = plant.q\n"
                      f"    return q, plant.dq, {currents}, sample(q), status_bits()\n")
        if isinstance(device, TorqueDevice):  # the D/A counts and servo-on lines through the drives
            # the record's voltage: Dac.volts's arithmetic inlined (a COMMAND.dac is 12 bits: in range)
            ns["dev_actuate"], ns["LO"], ns["VPC"] = device.actuate, device.dac.lo, device.dac.volts_per_count
            dacs = "".join(f"fw[{duty0 + j}], " for j in js)
            enables = "".join(f"fw[{enable0 + j}] == 1, " for j in js)
            act = ("def actuate(dq):\n"
                   f"    tau = dev_actuate(({dacs}), ({enables}), dq)\n"
                   "    plant_step(tau)\n"
                   f"    return ({''.join(f'LO + fw[{duty0 + j}] * VPC, ' for j in js)}), tau\n")
        else:
            act = ("def actuate(dq):\n"
                   + "".join(f"    v{j}, c{j} = output{j}(fw[{duty0 + j}], fw[{enable0 + j}] == 1)\n"
                             for j in js)
                   + f"    tau = ({''.join(f'step{j}(v{j}, c{j}, dq[{j}]), ' for j in js)})\n"
                   "    plant_step(tau)\n"
                   f"    return ({''.join(f'v{j}, ' for j in js)}), tau\n")
        exec("def sense(k, live):\n" + sense_body + act, ns)
        #: sense(k, live) -> (q, dq, motor currents, ADC counts, DIAG bits): tick k's sample, faults
        #: applied (``live`` gives the signals a fault's `when` condition tests, or None)
        self.sense: Callable[[int, Callable[[], dict[str, float]] | None], tuple[Any, ...]] = ns["sense"]
        #: actuate(dq) -> (terminal voltages, motor torques): the command in force through each
        #: H-bridge and motor (all bridges first, then the motors), and the plant's step over the
        #: tick with those torques
        self.actuate: Callable[[tuple[float, ...]], tuple[tuple[float, ...], tuple[float, ...]]] = (
            ns["actuate"])

        fw = self.fw
        motors = [joint.motor for joint in joints]
        zero_est = (0.0,) * (2 * n)
        estimate: Callable[[Any], tuple[float, ...]] = (
            estimator.step if estimator is not None else lambda adc: zero_est)
        position: Callable[[float], tuple[float, ...]] = getattr(traj, "position", None) or (
            lambda t: traj(t)[0])
        ns = {"fw": self.fw, "rec_tick": rec.tick, "dt": dt, "position": position, "plant": plant,
              "estimate": estimate}
        exec(layout.record_source(tick_rate_hz, "k, q, dq, tau, v, i, adc, sent, diag, link", (
            "r = position(k * dt)", "te = plant.tau_ext", "tf = plant.tau_friction", "ee = plant.ee",
            "est = estimate(adc)")), ns)
        #: record(k, q, dq, tau, v, i, adc, sent, diag, link): tick k to the log, after the plant's
        #: step (its tau_ext, tau_friction and ee are those of tick k), with the trajectory's
        #: reference and the online estimate from tick k's ADC counts
        self.record = ns["record"]
        state, w = layout.slots["fw_state"], layout.slots.get("w")

        def live() -> dict[str, float]:
            """The signals a fault's `when` condition may test, at the tick's start."""
            q, dq, te = plant.q, plant.dq, plant.tau_ext
            values: dict[str, float] = {}
            for j in range(n):
                values[f"q{j + 1}"] = q[j] * RAD2DEG
                values[f"dq{j + 1}"] = dq[j] * RAD2DEG
                values[f"tau_ext{j + 1}"] = te[j]
                values[f"current{j + 1}"] = motors[j].current if motors else 0.0
            values["fw_state"] = float(fw[state])
            if w is not None:
                values["w"] = fw[w]
            return values

        self.live = live
