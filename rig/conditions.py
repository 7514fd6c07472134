"""Conditions over a run's signals: ``|q1| > 10deg``, ``fw_state == SAFE``, ``t >= 2s``.

Grammar: ``[|]SIGNAL[|] OP NUMBER[UNIT]`` or ``SIGNAL OP NAME`` for the
firmware state (IDLE, RUN, SAFE), with OP one of < <= > >= == !=. Units are
converted to the signal's own (deg for angles, N.m, A, s). The same
condition evaluates on a log (arrays -> boolean array) and live in the loop
(scalars -> bool).
"""

from __future__ import annotations

import math
import operator
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

OPS: dict[str, Callable[[Any, Any], Any]] = {
    "<": operator.lt, "<=": operator.le, ">": operator.gt, ">=": operator.ge,
    "==": operator.eq, "!=": operator.ne,
}
STATES = {"IDLE": 0, "RUN": 1, "SAFE": 2}

_DEG = math.degrees(1.0)
#: every signal, in the order the listings give them: (name or per-joint stem, log field, scale to the
#: signal's unit, unit, what). ``joint``: signal ``STEMj`` is column j-1 of the field for j = 1..N;
#: ``adc_cur``: column N+j-1 of ``adc`` (the record holds pot1..potN, cur1..curN); an integer: that
#: column of the field; None: a scalar field. ``e`` derives from q - q_ref.
_TABLE: list[tuple[str, str, float, str, str | int | None]] = [
    ("t", "t", 1.0, "s", None),
    ("q", "q", _DEG, "deg", "joint"), ("dq", "dq", _DEG, "deg/s", "joint"), ("e", "e", _DEG, "deg", "joint"),
    ("tau_ext", "tau_ext", 1.0, "N.m", "joint"), ("tau_motor", "tau_motor", 1.0, "N.m", "joint"),
    ("current", "current", 1.0, "A", "joint"), ("duty", "duty", 1.0, "", "joint"),
    ("dac", "dac", 1.0, "", "joint"),
    ("f_hat", "f_hat", 1.0, "N.m", "joint"),
    ("w", "w", 1.0, "", None),
    ("fw_state", "fw_state", 1.0, "state", None),
    ("fw_faults", "fw_faults", 1.0, "", None),
    # every other logged field, so that a HIL test can name any of them (docs/hil-api.md)
    ("q_ref", "q_ref", _DEG, "deg", "joint"), ("q_d", "q_d", _DEG, "deg", "joint"),
    ("tau_friction", "tau_friction", 1.0, "N.m", "joint"), ("tau_cmd", "tau_cmd", 1.0, "N.m", "joint"),
    ("est_tau", "est_tau", 1.0, "N.m", "joint"), ("est_sigma", "est_sigma", 1.0, "N.m", "joint"),
    ("voltage", "voltage", 1.0, "V", "joint"), ("enable", "enable", 1.0, "", "joint"),
    ("s", "s", 1.0, "", "joint"), ("k_a", "k_a", 1.0, "", "joint"), ("k_b", "k_b", 1.0, "", "joint"),
    ("ee_x", "ee", 1.0, "m", 0), ("ee_y", "ee", 1.0, "m", 1), ("ee_z", "ee", 1.0, "m", 2),
    ("adc_pot", "adc", 1.0, "", "joint"), ("adc_cur", "adc", 1.0, "", "adc_cur"),
    ("diag", "diag", 1.0, "", None), ("sensor_sent", "sensor_sent", 1.0, "", None),
    ("tick", "tick", 1.0, "", None), ("cmd_tick", "cmd_tick", 1.0, "", None),
    ("fw_bad_frames", "fw_bad_frames", 1.0, "", None),
    ("link_tx_frames", "link_tx_frames", 1.0, "", None), ("link_rx_frames", "link_rx_frames", 1.0, "", None),
    ("link_bad_frames", "link_bad_frames", 1.0, "", None), ("link_drops", "link_drops", 1.0, "", None),
]
#: the per-joint stems: signal STEMj for joint j (q1 .. qN)
JOINT_STEMS = tuple(row[0] for row in _TABLE if row[4] in ("joint", "adc_cur"))
_JOINT_NAME = re.compile(r"([a-z_]*[a-z_])([0-9]+)")
Spec = tuple[str, int | None, float, str]
_SIGNALS: dict[int, dict[str, Spec]] = {}


class ConditionError(ValueError):
    pass


def default_joints() -> int:
    """The default device's joint count (the signals a condition may name when no device is given)."""
    from rig.recorder import DEFAULT_LAYOUT

    return int(DEFAULT_LAYOUT.n_joints or 1)


def signals(n_joints: int | None = None) -> dict[str, Spec]:
    """Every signal of a device with ``n_joints`` joints (default: the default device's), in listing
    order: name -> (log field, column or None, scale to the signal's unit, unit)."""
    n = default_joints() if n_joints is None else n_joints
    if n not in _SIGNALS:
        out: dict[str, Spec] = {}
        for name, fld, scale, unit, col in _TABLE:
            if col == "joint":
                out.update({f"{name}{j + 1}": (fld, j, scale, unit) for j in range(n)})
            elif col == "adc_cur":
                out.update({f"{name}{j + 1}": (fld, n + j, scale, unit) for j in range(n)})
            else:
                out[name] = (fld, col if isinstance(col, int) else None, scale, unit)
        _SIGNALS[n] = out
    return _SIGNALS[n]


def joint_range(stem: str, n_joints: int) -> str:
    """``q1, q2`` (up to three joints) or ``q1..q7``: a per-joint signal's names on a device."""
    if n_joints <= 3:
        return ", ".join(f"{stem}{j + 1}" for j in range(n_joints))
    return f"{stem}1..{stem}{n_joints}"


def signal_list(n_joints: int | None = None) -> str:
    """Every signal's name for a device, comma-separated (per-joint ones as ``q1..q7`` past three)."""
    n = default_joints() if n_joints is None else n_joints
    return ", ".join(joint_range(name, n) if col in ("joint", "adc_cur") else name
                     for name, _, _, _, col in _TABLE)


def signal_spec(name: str, n_joints: int | None = None) -> Spec:
    """(log field, column or None, scale, unit) of a signal of a device with ``n_joints`` joints;
    ConditionError, one line naming the signal and the valid ones, when it has no such signal."""
    n = default_joints() if n_joints is None else n_joints
    table = signals(n)
    spec = table.get(name)
    if spec is not None:
        return spec
    m = _JOINT_NAME.fullmatch(name)
    if m is not None and m.group(1) in JOINT_STEMS:
        stem = m.group(1)
        valid = f"1 joint: its {stem} signal is {stem}1" if n == 1 else (
            f"{n} joints: its {stem} signals are {stem}1..{stem}{n}")
        raise ConditionError(f"unknown signal {quoted(name)}: the device has {valid}")
    raise ConditionError(f"unknown signal {quoted(name)}; known: {signal_list(n)}")


def _row(name: str) -> tuple[str, str, float, str, str | int | None] | None:
    """The table's row of a signal, whatever the device's joint count (None: no such signal)."""
    m = _JOINT_NAME.fullmatch(name)
    for row in _TABLE:
        per_joint = row[4] in ("joint", "adc_cur")
        if (not per_joint and name == row[0]) or (per_joint and m is not None and m.group(1) == row[0]
                                                   and int(m.group(2)) >= 1):
            return row
    return None


def signal_field(name: str) -> str | None:
    """The log field a signal reads, whatever the device's joint count (None: no signal)."""
    row = _row(name)
    return None if row is None else row[1]


def signal_unit(name: str) -> str:
    """A signal's unit (deg, N.m, ...; '' without one, 'state' for fw_state), whatever the device's
    joint count; ConditionError for a name that is no signal of any device."""
    row = _row(name)
    if row is None:
        raise ConditionError(f"unknown signal {quoted(name)}; known: {signal_list()}")
    return row[3]


UNITS = {"deg": ("deg", 1.0), "rad": ("deg", math.degrees(1.0)), "s": ("s", 1.0), "ms": ("s", 1e-3),
         "N.m": ("N.m", 1.0), "mN.m": ("N.m", 1e-3), "A": ("A", 1.0), "mA": ("A", 1e-3),
         "deg/s": ("deg/s", 1.0), "V": ("V", 1.0), "m": ("m", 1.0), "mm": ("m", 1e-3)}

_RE = re.compile(r"^\s*(\|?)\s*([a-z_0-9]+)\s*(\|?)\s*(<=|>=|==|!=|<|>)\s*"
                 r"([-+0-9.eE]+|[A-Z]+)\s*([A-Za-z./]*)\s*$")


def quoted(v: str) -> str:
    """A piece of the user's text for an error message: ``'as written'``, or ``of N characters``
    when it is long (a message names a long value by its size, never echoes it)."""
    return repr(v) if len(v) <= 60 else f"of {len(v)} characters"


@dataclass(frozen=True)
class Condition:
    text: str
    signal: str
    absolute: bool
    op: str
    value: float

    def evaluate(self, values: Mapping[str, Any]) -> Any:
        """``values`` maps signal names to scalars or arrays (in the signals' units)."""
        x = values[self.signal]
        if self.absolute:
            x = np.abs(x)
        return OPS[self.op](x, self.value)

    def on_log(self, ticks: np.ndarray) -> np.ndarray:
        return np.asarray(self.evaluate({self.signal: signal_array(ticks, self.signal)}), dtype=bool)


def signal_array(ticks: np.ndarray, name: str) -> np.ndarray:
    """A signal over a run's ticks, in its unit; the record's joint count decides which signals it
    has (ConditionError, one line, for q3 on a 2-joint record)."""
    from rig.recorder import ticks_joints

    n = ticks_joints(ticks)
    field, col, scale, _ = signal_spec(name, n)
    have = ticks.dtype.names or ()
    for need in ("q", "q_ref") if field == "e" else (field,):
        if need not in have:
            own = ("a torque-class device's: its drives take the D/A counts " + joint_range("dac", n)
                   if "dac" in have else "a pwm-class device's: its H-bridges take " + joint_range("duty", n))
            raise ConditionError(f"signal {quoted(name)} is not in this run's log: its record has no "
                                 f"{need!r} field ({own})")
    if field == "e":
        arr = ticks["q"][:, col] - ticks["q_ref"][:, col]
    else:
        arr = ticks[field] if col is None else ticks[field][:, col]
    out: np.ndarray = np.asarray(arr, dtype=float) * scale
    return out


def parse_condition(text: str, n_joints: int | None = None) -> Condition:
    """A condition over the signals of a device with ``n_joints`` joints (default: the default
    device's); ConditionError names what does not fit."""
    m = _RE.match(text)
    if not m:
        raise ConditionError(f"condition {quoted(text)}: expected SIGNAL OP VALUE, e.g. '|q1| > 10deg' or "
                             f"'fw_state == SAFE'")
    bar1, name, bar2, op, raw, unit = m.groups()
    if bar1 != bar2:
        raise ConditionError(f"condition {quoted(text)}: unbalanced |…|")
    try:
        own = signal_spec(name, n_joints)[3]
    except ConditionError as err:
        raise ConditionError(f"condition {quoted(text)}: {err}") from None
    if raw.isalpha():
        if own != "state" or raw not in STATES:
            raise ConditionError(f"condition {quoted(text)}: {quoted(raw)} is a firmware state "
                                 f"({', '.join(STATES)}) and compares only with fw_state")
        if unit:
            raise ConditionError(f"condition {quoted(text)}: a state takes no unit; write {name} {op} {raw}")
        return Condition(text, name, bool(bar1), op, float(STATES[raw]))
    try:
        value = float(raw)
    except ValueError:
        raise ConditionError(f"condition {quoted(text)}: {quoted(raw)} is not a number; expected e.g. "
                             f"{name} {op} 10{own if own not in ('', 'state') else ''}") from None
    if not math.isfinite(value):
        raise ConditionError(f"condition {quoted(text)}: the value must be finite, got {quoted(raw)}")
    if own == "state":
        if unit or value not in STATES.values():
            states = ", ".join(f"{s} ({n})" for s, n in STATES.items())
            states = states.replace(", SAFE", " or SAFE")
            raise ConditionError(f"condition {quoted(text)}: fw_state is {states}; "
                                 f"compare it with one of them, e.g. {name} {op} SAFE")
        return Condition(text, name, bool(bar1), op, value)
    if unit:
        if unit not in UNITS or UNITS[unit][0] != own:
            raise ConditionError(
                f"condition {quoted(text)}: unit {quoted(unit)} does not fit {name} (in {own or 'no unit'})")
        value *= UNITS[unit][1]
        if not math.isfinite(value):  # 1e308rad is inf in degrees
            raise ConditionError(f"condition {quoted(text)}: the value must be finite, got {raw}{unit}")
    return Condition(text, name, bool(bar1), op, value)


def parse_duration(text: str, what: str = "time", finite: bool = True) -> float:
    """'5s', '250ms', '1.5' (s) -> seconds; ``finite``: refuse 1e999 (inf), which is a deadline
    every reaction meets and a window no run covers (a fault's schedule says so itself)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(ms|s)?\s*", text)
    if not m:
        raise ConditionError(f"{what} {quoted(text)}: expected a time like 5s, 250ms or 1.5")
    v = float(m.group(1))
    if finite and not math.isfinite(v):
        raise ConditionError(f"{what} {quoted(text)}: expected a finite time like 5s, 250ms or 1.5")
    return v * 1e-3 if m.group(2) == "ms" else v


#: what a torque-class device (the exoskeleton: drives in torque mode behind a D/A card, pots and an
#: F/T sensor on a bipolar A/D, docs/exoskeleton.md) does not have: its record keeps these columns
#: at 0 (``adc``'s slots after the pots hold the F/T counts and the dead-man bit, not currents)
TORQUE_ABSENT = {
    "current": "no current sensor (its drives close their own current loops): the log holds 0",
    "adc_cur": "no current sensor: the A/D's channels after the pots carry the F/T sensor and the "
               "dead-man bit (result.ticks['adc'])",
    "diag": "no H-bridge, so no DIAG pins: the log holds 0",
    "tau_friction": "no joint friction in its plant (the chain's losses are its transmission "
                    "efficiency): the log holds 0",
    "est_tau": "no Kalman estimate of the interaction torque (the rig runs it for the pwm class only): "
               "the log holds 0",
    "est_sigma": "no Kalman estimate of the interaction torque (the rig runs it for the pwm class only): "
                 "the log holds 0",
}


def device_absent(signal: str, torque: bool) -> str | None:
    """Why a device of the torque class (``torque``) or of the pwm class has no ``signal`` (one
    line), or None when it has it: the record of a torque-class device has ``dac`` in place of
    ``duty``, and keeps the TORQUE_ABSENT columns at 0."""
    row = _row(signal)
    if row is None:
        return None
    if torque and row[0] in TORQUE_ABSENT:
        return (f"{signal} is no signal of a torque-class device: it has {TORQUE_ABSENT[row[0]]}, and a "
                "check on it would pass without looking")
    if torque and row[0] == "duty":
        return f"{signal} is no signal of a torque-class device: its drives take the D/A counts dac{{j}}"
    if not torque and row[0] == "dac":
        return f"{signal} is no signal of a pwm-class device: its H-bridges take the duty duty{{j}}"
    return None


def unreported(controller: str, signal: str) -> str | None:
    """Why a run of ``controller`` has no ``signal``, or None when it has it: the firmware sends the
    message that carries it only at a higher telemetry level (rig/presets.py TELEMETRY_LEVEL,
    firmware_link/links.py UPLINK_MESSAGES, the catalogue's TickField), so the log keeps the
    column's default and a check on it would pass without looking."""
    from rig.presets import TELEMETRY_LEVEL

    field = signal_field(signal)
    if field is None or controller not in TELEMETRY_LEVEL:
        return None
    level = TELEMETRY_LEVEL[controller]
    message = _unsent_fields(level).get(field)
    if message is None:
        return None
    sent_by = ", ".join(c for c, lv in TELEMETRY_LEVEL.items() if lv > level)
    return (f"{signal} is not reported in this run: the firmware sends it in {message} at telemetry "
            f"level {level + 1} ({sent_by}), and a {controller} run uses level {level}, so the log "
            "holds its default")


_UNSENT: dict[int, dict[str, str]] = {}


def _unsent_fields(level: int) -> dict[str, str]:
    """Log field -> the firmware message that feeds it, for the messages not sent at ``level``."""
    if level not in _UNSENT:
        from firmware_link import load_catalogue
        from firmware_link.links import UPLINK_MESSAGES

        cat = load_catalogue()
        every = {m for msgs in UPLINK_MESSAGES.values() for m in msgs}
        out: dict[str, str] = {}
        for name in sorted(every - set(UPLINK_MESSAGES.get(level, ()))):
            for sig in cat[name].signals:
                if sig.tick_field:
                    out[sig.tick_field.split("[")[0]] = name
        _UNSENT[level] = out
    return _UNSENT[level]
