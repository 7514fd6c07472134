"""Everything the firmware says, checked against docs/protocol.md.

The loop hands every message it consumes to a :class:`ProtocolMonitor`; a
message that breaks a rule of the protocol is a *violation*: counted per
rule, the first few kept with their tick and details, and written to the
log as ``/event`` ``protocol_violation``. A run with violations fails unless
its scenario expects them (``[pass] protocol_violations``).

Rules (docs/protocol.md, "What the rig checks"):

``duty_range``      a COMMAND duty outside [-1, 1]
``state``           a COMMAND.state the protocol does not define
``fault_bits``      a COMMAND.faults bit the protocol does not define
``enable_not_run``  a bridge enabled while the state is not RUN
``tick_echo``       a COMMAND for a tick never sent, not a control tick, answered twice or
                    out of order, or (without link faults) an owed tick skipped
``answer``          an answer that is not TELEM_REF, TELEM_CTRL, [TELEM_GAIN, TELEM_IMP],
                    COMMAND in this order, or a TELEM_REF.tick that differs from the COMMAND's echo
``unexpected_id``   a message the firmware has no business sending during the run
                    (a rig-to-firmware id, IDENT, CONFIG_ACK)
``frame``           a firmware message with a catalogue id and the wrong length
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable
from typing import Any

from firmware_link.catalogue import Catalogue

#: COMMAND.faults bits docs/protocol.md defines (0..11)
DEFINED_FAULT_BITS = (1 << 12) - 1
STATE_RUN, STATE_SAFE = 1, 2
KEEP = 10  # violations kept with their details


class ProtocolMonitor:
    """Checks one run's firmware messages; see the module docstring for the rules.

    Parameters
    ----------
    cat
        The catalogue (ids, lengths, scaling, value tables).
    period
        Control period in ticks: only ticks ``k % period == 0`` are answered.
    telemetry_level
        The level asked for at CONFIG: which TELEM messages each answer carries.
    strict_ticks
        True when nothing on the wire can legitimately lose, delay or reorder a
        frame (no link faults): then an owed tick left unanswered, or an answer
        arriving for another tick than the one awaited, is a violation too.
    on_violation
        Called with ``(tick, rule, detail)`` for each violation (the log's event).
    """

    def __init__(self, cat: Catalogue, period: int, telemetry_level: int, *, strict_ticks: bool,
                 on_violation: Callable[[int, str, str], None] | None = None) -> None:
        cmd = cat["COMMAND"]
        self.period = period
        self.strict = strict_ticks
        self.on_violation = on_violation
        # COMMAND's fields by position: state, duty1..dutyN, enable1..enableN, faults (any joint count);
        # an all-torque device's dac1..dacN are 12-bit D/A counts, which cannot be out of range
        names = [sig.name for sig in cmd.signals]
        duty = "duty" if "duty1" in names else "dac"
        self.duty_raw_max = round(1.0 / cmd.scale("duty1", 1)) if duty == "duty" else 4095
        n = sum(1 for name in names if re.fullmatch(duty + r"[0-9]+", name))
        self._state_at, self._faults_at = names.index("state"), names.index("faults")
        d0, e0 = names.index(f"{duty}1"), names.index("enable1")
        #: COMMAND.faults bits defined for this device: 3N + 6, and the dead-man's (docs/protocol.md)
        self.defined_fault_bits = DEFINED_FAULT_BITS if n == 2 and duty == "duty" else (
            (1 << (3 * n + 6 + ("deadman" in cat["SENSOR"].index))) - 1)
        if names[d0:d0 + n] != [f"{duty}{j + 1}" for j in range(n)] or \
                names[e0:e0 + n] != [f"enable{j + 1}" for j in range(n)]:
            raise ValueError("catalogue: COMMAND's duty1..dutyN and enable1..enableN must each be in order, "
                             "one per joint")
        self._duties = slice(d0, d0 + n)
        # straight-line over the joints (the 1 kHz path): (state, faults, a duty out of range?,
        # a bridge enabled?) of a decoded COMMAND
        top = self.duty_raw_max
        ns: dict[str, Any] = {}
        exec(f"def fields(c):\n    return int(c[{self._state_at}]), int(c[{self._faults_at}]), "
             f"({' or '.join(f'abs(c[{d0 + j}]) > {top}' for j in range(n))}), "
             f"bool({' or '.join(f'c[{e0 + j}]' for j in range(n))})\n", ns)
        self._fields: Callable[[tuple[float, ...]], tuple[int, int, bool, bool]] = ns["fields"]
        self.states = {v: k for k, v in cat.choices("COMMAND", "state").items()}
        self.cmd_id = cmd.frame_id
        self.tref_id = cat["TELEM_REF"].frame_id
        answer = ["TELEM_REF", "TELEM_CTRL"] + (["TELEM_GAIN", "TELEM_IMP"] if telemetry_level >= 1 else [])
        self.answer_ids = tuple(cat[n].frame_id for n in answer)
        self.answer_names = tuple(answer)
        self.names = {i: m.name for i, m in cat.by_id.items()}
        fw_ids = {cat[n].frame_id for n in ("COMMAND", "TELEM_REF", "TELEM_CTRL", "TELEM_GAIN", "TELEM_IMP")}
        self.unexpected_ids = frozenset(set(self.names) - fw_ids)
        self.count = 0
        self.by_rule: Counter[str] = Counter()
        self.first: list[dict[str, Any]] = []
        self._group: list[int] = []
        self._tref_tick: int | None = None
        #: the newest tick answered (full width), -1 before the first answer
        self.last_answered = -1

    # -- reporting ----------------------------------------------------------------
    def violation(self, tick: int, rule: str, detail: str) -> None:
        self.count += 1
        self.by_rule[rule] += 1
        if len(self.first) < KEEP:
            self.first.append({"tick": tick, "rule": rule, "detail": detail})
        if self.on_violation is not None:
            self.on_violation(tick, rule, detail)

    def summary(self) -> dict[str, Any]:
        return {"count": self.count, "by_rule": dict(sorted(self.by_rule.items())), "first": list(self.first)}

    def describe(self) -> str:
        """One line: how many, of which rules, and the first one."""
        if not self.count:
            return "none"
        rules = ", ".join(f"{r} x{n}" for r, n in sorted(self.by_rule.items()))
        f = self.first[0]
        return f"{self.count} ({rules}); first at tick {f['tick']}: {f['detail']}"

    # -- messages -----------------------------------------------------------------
    def telemetry(self, mid: int, payload_tick: int | None, tick: int) -> None:
        """A TELEM_* message of the answer being built; ``payload_tick`` is TELEM_REF.tick."""
        self._group.append(mid)
        if mid == self.tref_id:
            self._tref_tick = payload_tick

    def unexpected(self, mid: int, tick: int) -> None:
        self.violation(tick, "unexpected_id",
                       f"the firmware sent {self.names.get(mid, hex(mid))} (id {mid:#04x}) during the run")

    def bad_length(self, mid: int, length: int, want: int, tick: int) -> None:
        self.violation(tick, "frame", f"{self.names.get(mid, hex(mid))} of {length} bytes (the catalogue "
                                      f"says {want})")

    def command(self, c: tuple[float, ...], answered: int, tick: int) -> None:
        """One COMMAND (raw fields in DBC order); ``answered`` is the full tick it echoes.

        Checks the fields and the answer sequence; the loop checks the echo (it knows
        which tick is owed) and calls :meth:`echo_violation`.
        """
        state, faults, over, enabled = self._fields(c)
        if over:
            duties, top = c[self._duties], self.duty_raw_max
            shown = " / ".join(f"{d / top:g}" for d in duties)
            self.violation(tick, "duty_range", f"COMMAND({answered}) duty {shown} outside [-1, 1]")
        if state not in self.states:
            self.violation(tick, "state", f"COMMAND({answered}) state {state} (defined: "
                                          f"{', '.join(f'{v} {k}' for v, k in sorted(self.states.items()))})")
        if faults & ~self.defined_fault_bits:
            self.violation(tick, "fault_bits", f"COMMAND({answered}) faults {faults:#06x}: bits "
                                               f"{faults & ~self.defined_fault_bits:#06x} are not defined")
        if enabled and state != STATE_RUN:
            self.violation(tick, "enable_not_run", f"COMMAND({answered}) enables a bridge in state "
                                                   f"{self.states.get(state, state)}")
        group = tuple(self._group)
        if group != self.answer_ids:
            got = ", ".join(self.names.get(m, hex(m)) for m in group) or "nothing"
            self.violation(tick, "answer", f"COMMAND({answered}) came after {got}; expected "
                                           f"{', '.join(self.answer_names)}")
        elif self._tref_tick is not None and self._tref_tick != answered & 0xFFF:
            self.violation(tick, "answer", f"TELEM_REF.tick {self._tref_tick} but COMMAND.tick_echo "
                                           f"{answered & 0xFFF} in the same answer")
        self._group.clear()
        self._tref_tick = None

    def safe_report(self, c: tuple[float, ...], answered: int) -> bool:
        """A repeat of the last answered tick is legitimate when it reports the safe state
        (a wall-clock watchdog tripped between ticks: docs/protocol.md)."""
        state, _, _, enabled = self._fields(c)
        return answered == self.last_answered and state == STATE_SAFE and not enabled

    def echo_violation(self, tick: int, detail: str) -> None:
        self.violation(tick, "tick_echo", detail)

    def control_tick(self, full: int) -> bool:
        return full % self.period == 0
