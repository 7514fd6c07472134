"""Pass criteria: assertions over a run's recorded signals.

In a scenario, each ``[[criteria]]`` table is one of

    { name = "…", max = "|tau_ext1|", window = "2s-9s", below = 0.2 }    # also min, rms; above
    { name = "…", after = "fault 0", expect = "fw_state == SAFE", within = "10ms" }

A statistic criterion takes max, min or rms of a signal (rig/conditions.py
names; |x| for the absolute value) over a window (default: the whole run) and
compares it with ``below`` and/or ``above`` (in the signal's unit); a window
that reaches past the run's end fails, as in the hil API (nothing was checked
there). A reaction criterion measures the time from the moment ``after``
first holds — a condition, or ``fault N`` for the onset of the scenario's N-th
fault — to the first tick at which ``expect`` holds, and passes when that is
at most ``within``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

import numpy as np

from rig.conditions import (
    Condition,
    ConditionError,
    parse_condition,
    parse_duration,
    quoted,
    signal_array,
    signal_spec,
)
from rig.recorder import ticks_joints


class CriterionError(ValueError):
    pass


@dataclass(frozen=True)
class StatCriterion:
    name: str
    stat: str  # max, min, rms
    signal: str
    absolute: bool
    window: tuple[float, float | None]
    below: float | None
    above: float | None

    def evaluate(self, ticks: np.ndarray, onsets: list[float | None], end_s: float) -> dict[str, Any]:
        """The statistic over the window of a run that covered 0 s to ``end_s`` (ticks / rate). A window
        reaching past ``end_s`` fails, as in the hil API: nothing was checked after the run's end."""
        t = ticks["t"]
        lo, hi = self.window
        if lo >= end_s or (hi is not None and hi > end_s + 1e-9):
            text = f"{lo:g}s" + (f"-{hi:g}s" if hi is not None else "")
            return {"name": self.name, "value": None, "passed": False,
                    "why": f"window {text} reaches outside the run, which covers 0 s to {end_s:g} s "
                           f"({len(t)} ticks): nothing was checked after {end_s:g} s; shorten the window "
                           "or run longer (duration)"}
        sel = (t >= lo) & (t <= (hi if hi is not None else np.inf))
        try:
            x = signal_array(ticks, self.signal)[sel]
        except ConditionError as err:  # a signal the run's device does not have: nothing was checked
            return {"name": self.name, "value": None, "passed": False, "why": str(err)}
        if self.absolute:
            x = np.abs(x)
        if len(x) == 0:
            return {"name": self.name, "value": None, "passed": False, "why": "the window holds no tick"}
        if self.stat == "max":
            value = float(np.max(x))
        elif self.stat == "min":
            value = float(np.min(x))
        else:
            value = float(np.sqrt(np.mean(x**2)))
        ok = (self.below is None or value < self.below) and (self.above is None or value > self.above)
        return {"name": self.name, "value": value, "below": self.below, "above": self.above, "passed": ok,
                "unit": signal_spec(self.signal, ticks_joints(ticks))[3]}


@dataclass(frozen=True)
class ReactionCriterion:
    name: str
    after: Condition | int  # a condition, or the index of a fault
    expect: Condition
    within: float  # s

    def evaluate(self, ticks: np.ndarray, onsets: list[float | None], end_s: float) -> dict[str, Any]:
        base = {"name": self.name, "deadline_ms": self.within * 1e3}
        try:
            ms = measure_reaction(ticks, self.after, self.expect, onsets)
        except ConditionError as err:  # a signal the run's device does not have: nothing was checked
            return base | {"value": None, "passed": False, "why": str(err)}
        if ms is None:
            return base | {"value": None, "passed": False, "why": "the trigger or the reaction never came"}
        return base | {"value": ms, "unit": "ms", "passed": ms <= self.within * 1e3 + 1e-9}


def measure_reaction(ticks: np.ndarray, after: Condition | int, expect: Condition,
                     onsets: list[float | None]) -> float | None:
    """Milliseconds from the trigger to the first tick at or after it where ``expect`` holds."""
    t = ticks["t"]
    if isinstance(after, int):
        if after >= len(onsets) or onsets[after] is None:
            return None
        t0 = float(onsets[after])  # type: ignore[arg-type]
    else:
        hit = np.flatnonzero(after.on_log(ticks))
        if not len(hit):
            return None
        t0 = float(t[hit[0]])
    ok = expect.on_log(ticks) & (t >= t0 - 1e-12)
    idx = np.flatnonzero(ok)
    return float((t[idx[0]] - t0) * 1e3) if len(idx) else None


Criterion = StatCriterion | ReactionCriterion


def _window(text: str) -> tuple[float, float | None]:
    m = re.fullmatch(r"\s*([^-]+?)\s*(?:-\s*(.+?))?\s*", text)
    if not m:
        raise CriterionError(f"window {quoted(text)}: expected START[-STOP], e.g. 2s-9s")
    lo = parse_duration(m.group(1), "window start")
    hi = parse_duration(m.group(2), "window stop") if m.group(2) else None
    if hi is not None and hi <= lo:
        raise CriterionError(f"window {quoted(text)}: stop is not after start")
    return lo, hi


def parse_criterion(table: dict[str, Any], index: int, n_faults: int,
                    n_joints: int | None = None) -> Criterion:
    """Build a criterion from its scenario table, over the signals of a device with ``n_joints``
    joints (default: the default device's); CriterionError names the key."""
    name = table.get("name", f"criterion {index}")
    if not isinstance(name, str):
        raise CriterionError(f".name: expected a string, got {_short(name)}")
    stats = [k for k in ("max", "min", "rms") if k in table]
    _check_types(table)
    try:
        if stats:
            allowed = {"name", stats[0], "window", "below", "above"}
            _check_keys(table, allowed)
            if len(stats) > 1:
                raise CriterionError(f"takes one of max, min, rms, got {', '.join(stats)}")
            raw = table[stats[0]]
            absolute, sig = _stat_signal(stats[0], raw, n_joints)
            below, above = table.get("below"), table.get("above")
            if below is None and above is None:
                raise CriterionError("needs below = NUMBER and/or above = NUMBER")
            for key, v in (("below", below), ("above", above)):
                if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
                    raise CriterionError(f"{key}: expected a number, got {v!r}")
            if below is not None and above is not None and below <= above:
                raise CriterionError(f"below {below:g} and above {above:g}: no value is both below "
                                     f"{below:g} and above {above:g}, so the criterion could only fail; "
                                     "give a band with above < below, or one of them")
            window = _window(str(table["window"])) if "window" in table else (0.0, None)
            return StatCriterion(name, stats[0], sig, absolute, window,
                                 None if below is None else float(below),
                                 None if above is None else float(above))
        if "expect" in table:
            _check_keys(table, {"name", "after", "expect", "within"})
            for key in ("after", "within"):
                if key not in table:
                    raise CriterionError(f"a reaction criterion needs {key}")
            after_text = str(table["after"]).strip()
            m = re.fullmatch(r"fault\s+(\d+)", after_text)
            if m:
                idx = int(m.group(1))
                if idx >= n_faults:
                    raise CriterionError(f"after: there is no fault {idx} (the scenario has {n_faults})")
                after: Condition | int = idx
            else:
                after = parse_condition(after_text, n_joints)
            return ReactionCriterion(name, after, parse_condition(str(table["expect"]), n_joints),
                                     parse_duration(str(table["within"]), "within"))
    except ConditionError as err:
        raise CriterionError(str(err)) from None
    raise CriterionError("expected a statistic (max/min/rms = SIGNAL) or a reaction (after, expect, within)")


#: the keys that hold text, and what the text is: a number stands for seconds in a window or a deadline
_TEXT_KEYS = {"max": ("a signal name", False), "min": ("a signal name", False),
              "rms": ("a signal name", False), "window": ('a window like "2s-9s"', True),
              "within": ('a time like "5ms"', True), "after": ('a condition or "fault N"', False),
              "expect": ('a condition like "fw_state == SAFE"', False)}
_STAT_RE = re.compile(r"\s*(\|?)\s*([a-z_0-9]+)\s*(\|?)\s*")


def _short(v: Any) -> str:
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _check_types(table: dict[str, Any]) -> None:
    """Text keys hold text (a window or a deadline may be a number of seconds), never a list,
    a table or a boolean that str() would turn into something else."""
    for key, (what, number_ok) in _TEXT_KEYS.items():
        if key not in table:
            continue
        v = table[key]
        if isinstance(v, str) or (number_ok and isinstance(v, int | float) and not isinstance(v, bool)):
            continue
        raise CriterionError(f".{key}: expected {what}"
                             + (" (or a number of seconds)" if number_ok else "") + f", got {_short(v)}")


def _stat_signal(stat: str, raw: str, n_joints: int | None = None) -> tuple[bool, str]:
    """(absolute, signal) of ``max = "|x|"``: the condition grammar's rule for the bars."""
    m = _STAT_RE.fullmatch(raw)
    if not m:
        raise CriterionError(f"{stat} {quoted(raw)}: expected SIGNAL or |SIGNAL|, e.g. \"|tau_ext1|\"")
    bar1, sig, bar2 = m.groups()
    if bar1 != bar2:
        raise CriterionError(f"{stat} {quoted(raw)}: unbalanced |…|; write |{sig}| for its magnitude "
                             f"or {sig}")
    try:
        signal_spec(sig, n_joints)
    except ConditionError as err:
        raise CriterionError(f"{stat}: {err}") from None
    return bool(bar1), sig


def _check_keys(table: dict[str, Any], allowed: set[str]) -> None:
    extra = sorted(set(table) - allowed)
    if extra:
        raise CriterionError(f"unknown key {quoted(extra[0])}; known here: {', '.join(sorted(allowed))}")


def signals_named(criterion: Criterion) -> list[str]:
    """The signals a criterion reads: its statistic's, or its conditions'."""
    if isinstance(criterion, StatCriterion):
        return [criterion.signal]
    return [c.signal for c in (criterion.after, criterion.expect) if isinstance(c, Condition)]
