"""The public API for HIL tests (the ``hil`` pytest fixture gives a :class:`Hil`).

    def test_holds_the_head(hil):
        result = hil.run("lateral_bending", duration=5.0, faults=["pot2:noise=2"])
        result.assert_max("|e1|", below="1deg")

A run is a closed-loop lockstep run (simulated time: ``duration`` is the
run's length in simulated seconds, never wall-clock). Every argument of
:meth:`Hil.run` goes through the scenario language's validators
(rig/scenario.py), so a wrong controller, preset, fault or patient fails
with the same one-line message a scenario file would get. Every assertion
draws its signal with its limit (passing or failing) and records its margin
for the report; a failed one also says where the signal peaked and when it
first crossed. docs/hil-api.md is the reference.
"""

from __future__ import annotations

import copy
import json
import math
import re
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from firmware_link.devicecat import MAX_JOINTS as DEVICE_MAX_JOINTS
from rig.conditions import (
    STATES,
    Condition,
    ConditionError,
    device_absent,
    parse_condition,
    parse_duration,
    signal_unit,
    unreported,
)
from rig.criteria import CriterionError, signals_named
from rig.criteria import _window as parse_window_text
from rig.errors import ScenarioError
from rig.faults import Fault, parse_fault
from rig.loop import Run
from rig.recorder import Log, read_log
from rig.scenario import DEFAULT_SCENARIO, FixtureConfig, Scenario, load_scenario
from rig.verdict import judge

#: a fault built by ``hil.fault`` is checked against the grammar for the largest device the
#: catalogue generator makes; ``hil.run`` checks it against the run's own
ANY_JOINTS = DEVICE_MAX_JOINTS

#: a window: "2s-3s", "2s-" (to the end of the run), (2.0, 3.0) in s, or None (the whole run)
Window = str | tuple[float, float] | None
Limit = float | int | str


class HilAssertionError(AssertionError):
    """A failed HIL assertion; ``figure`` shows the signal around the moment it failed."""

    def __init__(self, message: str, figure: Path | None = None) -> None:
        super().__init__(message + (f"\n  figure: {figure}" if figure else ""))
        self.figure = figure


class HilUsageError(ValueError):
    """A wrong argument to ``hil.run`` or an assertion; the message names it and the fix."""


@dataclass
class Check:
    """One assertion's outcome: what the report's summary and JUnit properties show."""

    kind: str  # max, min, holds, rmse, expect, reaction
    text: str  # what was asserted, e.g. "|e1| < 1 deg over 0 s-2 s"
    passed: bool
    value: float | None  # peak, RMSE, delay (in ``unit``)
    limit: float | None
    unit: str
    margin: str  # e.g. "peak 0.42 deg of < 1 deg" or "3 ms of 5 ms"
    t: float | None = None  # when the peak / the event happened (s)
    figure: str | None = None
    run: int = 0


@dataclass
class HilResult:
    """One run: its configuration, metrics (as ``rig run --json``), log and signals."""

    metrics: dict[str, Any]
    log: Path
    out_dir: Path
    figures: list[Path] = field(default_factory=list)
    failures: list[Path] = field(default_factory=list)
    config: dict[str, Any] = field(default_factory=dict)
    checks: list[Check] = field(default_factory=list)
    fault_spans: list[tuple[str, float | None, float | None]] = field(default_factory=list)
    index: int = 1
    draw: bool = True
    _log: Log | None = None

    def __repr__(self) -> str:
        c = self.config
        faults = ", ".join(c.get("faults", [])) or "none"
        return (f"<HilResult run{self.index} {c.get('scenario', '?')} {c.get('controller', '?')}/"
                f"{c.get('preset', '?')} seed={c.get('seed')} faults=[{faults}] "
                f"{self.metrics.get('ticks', '?')} ticks>")

    @property
    def data(self) -> Log:
        if self._log is None:
            self._log = read_log(self.log)
        return self._log

    @property
    def ticks(self) -> np.ndarray:
        return self.data.ticks

    @property
    def t(self) -> np.ndarray:
        return np.asarray(self.ticks["t"])

    @property
    def end_s(self) -> float:
        """The simulated time the run covered: ticks run / tick rate (s)."""
        rate = float(self.data.meta.get("tick_rate_hz", 1000))
        return len(self.t) / rate

    def signal(self, name: str) -> np.ndarray:
        """A signal by name (docs/hil-api.md lists them, in their units); ``|x|`` for the absolute value."""
        __tracebackhide__ = True
        absolute, base = _split_abs(name)
        x = _signal_array(self.ticks, base)
        self._check_reported(base)
        return np.abs(x) if absolute else x

    def _check_reported(self, base: str) -> None:
        """A signal the firmware does not send at this run's telemetry level is no signal of the run:
        its column holds the default, and an assertion on it would pass without looking."""
        __tracebackhide__ = True
        why = unreported(str(self.data.meta.get("controller", "")), base)
        if why is None:  # a torque-class device's record has dac in place of duty
            why = device_absent(base, "dac" in (self.ticks.dtype.names or ()))
        if why is not None:
            raise HilUsageError(f"{why} (docs/hil-api.md)")

    @property
    def n_joints(self) -> int:
        """The joint count of the run's device (its log's record)."""
        return self.data.n_joints

    def _cond(self, text: str, where: str) -> Condition:
        __tracebackhide__ = True
        cond = _condition(text, where, self.n_joints)
        _signal_array(self.ticks[:0], cond.signal)  # one the record does not hold (duty, torque class)
        self._check_reported(cond.signal)
        return cond

    # -- windows ------------------------------------------------------------------------
    def window(self, window: Window) -> tuple[float, float, np.ndarray]:
        """(start, stop, selection) of a window; both bounds inclusive. A window that reaches
        outside the run fails: the assertion could not look at what it claims to check."""
        __tracebackhide__ = True
        t, end = self.t, self.end_s
        if window is None:
            return 0.0, end, np.ones(len(t), dtype=bool)
        if isinstance(window, str):
            try:
                open_end = window.strip().endswith("-")
                lo, hi_opt = parse_window_text(window.strip()[:-1] if open_end else window)
                if open_end and hi_opt is not None:
                    raise CriterionError(f"window {window!r}: expected START-STOP or START-")
            except (CriterionError, ConditionError) as err:
                raise HilUsageError(f"window={window!r}: {err}") from None
            hi = end if hi_opt is None else hi_opt
            text = window
        elif isinstance(window, tuple | list) and len(window) == 2:
            if not all(isinstance(x, int | float | np.floating) and not isinstance(x, bool)
                       and math.isfinite(x) for x in window):
                raise HilUsageError(f"window={window!r}: expected a (start_s, stop_s) pair of finite numbers")
            lo, hi = float(window[0]), float(window[1])
            text = f"{lo:g}s-{hi:g}s"
            if not hi > lo:
                raise HilUsageError(f"window={window!r}: stop is not after start")
        else:
            raise HilUsageError(f"window={window!r}: expected 'START-STOP' like '2s-3s', 'START-' "
                                "(to the end), or a (start_s, stop_s) pair")
        if lo < 0 or hi > end + 1e-9:
            raise HilAssertionError(
                f"window {text} reaches outside the run, which covers 0 s to {end:g} s "
                f"({len(t)} ticks): nothing was checked after {end:g} s; shorten the window or run "
                f"longer (duration=)")
        sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
        if not sel.any():
            raise HilAssertionError(f"window {text} holds no tick of the run (0 s to {end:g} s)")
        return lo, hi, sel

    # -- assertions ---------------------------------------------------------------------
    def assert_max(self, signal: str, below: Limit, window: Window = None) -> float:
        """The signal stays strictly below ``below`` over the window; returns its peak.

        ``below`` is a number in the signal's unit, a quantity ("1deg", "250mN.m") or, for
        ``fw_state``, a state name (SAFE, RUN, IDLE)."""
        __tracebackhide__ = True
        return self._bound("max", signal, "<", below, window)

    def assert_min(self, signal: str, above: Limit, window: Window = None) -> float:
        """The signal stays strictly above ``above`` over the window; returns its minimum."""
        __tracebackhide__ = True
        return self._bound("min", signal, ">", above, window)

    def assert_holds(self, condition: str, window: Window = None) -> None:
        """The condition (the scenario's condition language) holds at every tick of the window."""
        __tracebackhide__ = True
        cond = self._cond(condition, "assert_holds")
        lo, hi, sel = self.window(window)
        ok = cond.on_log(self.ticks)
        bad = np.flatnonzero(sel & ~ok)
        x = self._cond_signal(cond)
        n = int(sel.sum())
        where = f"over {_span(lo, hi)}"
        if len(bad):
            k = int(bad[0])
            worst = self._worst(cond, x, sel)
            msg = (f"{condition!r} does not hold {where}: first fails at t = {self.t[k]:.3f} s "
                   f"({self._value_text(cond.signal, x[k])}); fails at {len(bad)} of {n} ticks"
                   + (f"; worst {self._value_text(cond.signal, x[worst])} at t = {self.t[worst]:.3f} s"
                      if worst is not None and worst != k else ""))
            self._record("holds", f"{condition} {where}", False, None, cond,
                         f"fails at {len(bad)} of {n} ticks", self.t[k], lo, hi, k, msg)
        self._record("holds", f"{condition} {where}", True, None, cond, f"holds at all {n} ticks",
                     None, lo, hi, None, "")

    def assert_rmse(self, max_deg: float, joints: Sequence[int] | None = None,
                    window: Window = None) -> list[float]:
        """The RMS tracking error, ground truth q against the rig's reference q_ref, is at most
        ``max_deg`` for each of ``joints`` (1-based; default every joint of the run's device) over
        the window; returns the RMSEs."""
        __tracebackhide__ = True
        if isinstance(max_deg, bool) or not isinstance(max_deg, int | float | np.floating) \
                or not math.isfinite(max_deg) or max_deg <= 0:
            raise HilUsageError(f"assert_rmse(max_deg={max_deg!r}): expected a finite number of degrees > 0")
        n = self.n_joints
        valid = "joint 1" if n == 1 else f"joints 1..{n}"
        if joints is None:
            joints = range(1, n + 1)
        elif not len(joints):  # no joint: nothing would be checked, and the assertion would pass
            raise HilUsageError(f"joints={tuple(joints)!r}: name one or more of the device's {valid}, or "
                                "leave it out for all")
        for j in joints:
            if isinstance(j, bool) or not isinstance(j, int | np.integer) or not 1 <= j <= n:
                raise HilUsageError(f"joints={tuple(joints)!r}: the device has {valid}")
        lo, hi, sel = self.window(window)
        out = []
        for j in joints:
            e = self.signal(f"e{j}")[sel]
            v = float(np.sqrt(np.mean(e**2)))
            out.append(v)
            cond = parse_condition(f"|e{j}| <= {max_deg!r}", n)
            k_sel = int(np.argmax(np.abs(e)))
            k = int(np.flatnonzero(sel)[k_sel])
            margin = f"RMSE {v:.3g} deg of <= {max_deg:g}"
            text = f"RMSE(e{j}) <= {max_deg:g} deg over {_span(lo, hi)}"
            if v > max_deg:
                msg = (f"RMSE of q{j} against q_ref is {v:.3f} deg over {_span(lo, hi)}; expected at most "
                       f"{max_deg:g} deg (largest error {e[k_sel]:+.3f} deg at t = {self.t[k]:.3f} s)")
                self._record("rmse", text, False, v, cond, margin, self.t[k], lo, hi, k, msg, limit=max_deg)
            self._record("rmse", text, True, v, cond, margin, self.t[k], lo, hi, k, "", limit=max_deg)
        return out

    def expect(self, condition: str, after: str | float | None = None,
               within: str | float | None = None) -> float:
        """The simulated time (s) of the first tick at or after ``after`` where ``condition`` holds.

        ``after``: None (the run's start), ``"fault N"`` (the onset of fault N), a time ("1.5s",
        or a number of seconds), or a condition (its first tick). ``within``: a deadline from
        ``after`` ("5ms", or s)."""
        __tracebackhide__ = True
        cond = self._cond(condition, "expect")
        t0, after_text = self._trigger(after)
        limit_s = None if within is None else _duration(within, "within")
        t = self.t
        ok = cond.on_log(self.ticks) & (t >= t0 - 1e-12)
        idx = np.flatnonzero(ok)
        deadline = f" within {limit_s * 1e3:g} ms" if limit_s is not None else ""
        text = f"{condition} after {after_text}{deadline}"
        if not len(idx):
            msg = (f"{condition!r} never held after {after_text} (t = {t0:.3f} s) up to the run's end at "
                   f"{self.end_s:g} s" + (f"; expected{deadline}" if deadline else ""))
            k = int(np.searchsorted(t, t0))
            self._record("expect", text, False, None, cond, "never", None, t0, self.end_s,
                         min(k, len(t) - 1), msg, limit=None if limit_s is None else limit_s * 1e3)
        k = int(idx[0])
        delay_ms = float((t[k] - t0) * 1e3)
        lim_ms = None if limit_s is None else limit_s * 1e3
        margin = f"{delay_ms:.0f} ms" + (f" of {lim_ms:g} ms" if lim_ms is not None else "")
        if lim_ms is not None and delay_ms > lim_ms + 1e-9:
            msg = (f"{condition!r} after {after_text} took {delay_ms:.0f} ms (t = {t0:.3f} s to "
                   f"{t[k]:.3f} s); expected within {lim_ms:g} ms")
            self._record("expect", text, False, delay_ms, cond, margin, float(t[k]), t0, float(t[k]), k, msg,
                         limit=lim_ms)
        self._record("expect", text, True, delay_ms, cond, margin, float(t[k]), t0, float(t[k]), k, "",
                     limit=lim_ms)
        return float(t[k])

    def assert_reaction(self, after: str | float, expect: str, within: str | float) -> float:
        """Milliseconds from ``after`` to the first tick where ``expect`` holds; fails past ``within``."""
        __tracebackhide__ = True
        t0, _ = self._trigger(after)
        return (self.expect(expect, after=after, within=within) - t0) * 1e3

    # -- internals ----------------------------------------------------------------------
    def _bound(self, kind: str, signal: str, op: str, limit: Limit, window: Window) -> float:
        __tracebackhide__ = True
        _, base = _split_abs(signal)
        _signal_array(self.ticks[:0], base)  # names the unknown signal
        self._check_reported(base)
        if not isinstance(limit, str) and (isinstance(limit, bool)
                                           or not isinstance(limit, int | float | np.floating)):
            word = "below" if kind == "max" else "above"
            raise HilUsageError(f"assert_{kind}({word}={limit!r}): expected a number, a quantity like "
                                "'1deg', or a state name for fw_state")
        lim_text = limit if isinstance(limit, str) else repr(float(limit))
        cond = self._cond(f"{signal} {op} {lim_text}", f"assert_{kind}")
        lo, hi, sel = self.window(window)
        x = self.signal(signal)
        xs = np.where(sel, x, -np.inf if kind == "max" else np.inf)
        k = int(np.argmax(xs) if kind == "max" else np.argmin(xs))
        peak = float(x[k])
        unit = signal_unit(base)
        lim_show = self._value_text(base, cond.value)
        word = "peak" if kind == "max" else "minimum"
        margin = f"{word} {self._value_text(base, peak)} of {op} {lim_show}"
        text = f"{signal} {op} {lim_show} over {_span(lo, hi)}"
        bad = np.flatnonzero(sel & ~cond.on_log(self.ticks))
        if len(bad):
            first = int(bad[0])
            verb = "peaked at" if kind == "max" else "fell to"
            side = "at or above" if kind == "max" else "at or below"
            msg = (f"{signal} {verb} {self._value_text(base, peak)} at t = {self.t[k]:.3f} s "
                   f"over {_span(lo, hi)}; expected {op} {lim_show}; first {side} it at t = "
                   f"{self.t[first]:.3f} s ({self._value_text(base, x[first])}); {len(bad)} of "
                   f"{int(sel.sum())} ticks {side} the limit")
            self._record(kind, text, False, peak, cond, margin, float(self.t[k]), lo, hi, k, msg, unit=unit)
        self._record(kind, text, True, peak, cond, margin, float(self.t[k]), lo, hi, k, "", unit=unit)
        return peak

    def _trigger(self, after: str | float | None) -> tuple[float, str]:
        __tracebackhide__ = True
        if after is None:
            return 0.0, "the start"
        if isinstance(after, int | float | np.floating) and not isinstance(after, bool):
            return _duration(after, "after"), f"{float(after):g} s"  # a time, e.g. one expect returned
        if not isinstance(after, str):
            raise HilUsageError(f"after={after!r}: expected None, 'fault N', a time or a condition")
        m = re.fullmatch(r"\s*fault\s+(\d+)\s*", after)
        if m:
            i = int(m.group(1))
            faults = self.metrics.get("faults", [])
            if i >= len(faults):
                have = "; ".join(f"fault {n} = {f['spec']}" for n, f in enumerate(faults)) or "no faults"
                raise HilUsageError(f"after={after!r}: there is no fault {i}; this run has {have}")
            onset = faults[i].get("onset_s")
            if onset is None:
                raise HilAssertionError(f"fault {i} ({faults[i]['spec']}) never became active in this run, "
                                        "so nothing can be timed from it")
            return float(onset), f"fault {i} ({faults[i]['spec']})"
        if re.fullmatch(r"\s*[0-9.eE+]+\s*(ms|s)?\s*", after):
            return _duration(after, "after"), after.strip()
        cond = self._cond(after, "after")
        hit = np.flatnonzero(cond.on_log(self.ticks))
        if not len(hit):
            raise HilAssertionError(f"after={after!r} never held in this run, so nothing can be timed "
                                    "from it")
        return float(self.t[hit[0]]), f"{after!r}"

    def _cond_signal(self, cond: Condition) -> np.ndarray:
        x = self.signal(cond.signal)
        return np.abs(x) if cond.absolute else x

    def _worst(self, cond: Condition, x: np.ndarray, sel: np.ndarray) -> int | None:
        if cond.op in ("<", "<="):
            return int(np.argmax(np.where(sel, x, -np.inf)))
        if cond.op in (">", ">="):
            return int(np.argmin(np.where(sel, x, np.inf)))
        return None

    @staticmethod
    def _value_text(signal: str, v: float) -> str:
        unit = signal_unit(signal)
        if unit == "state":
            names = {n: s for s, n in STATES.items()}
            return names.get(int(v), f"state {int(v)}")
        return f"{v:.4g}" + (f" {unit}" if unit else "")

    def _record(self, kind: str, text: str, passed: bool, value: float | None, cond: Condition, margin: str,
                t: float | None, lo: float, hi: float, k: int | None, message: str,
                limit: float | None = None, unit: str | None = None) -> None:
        __tracebackhide__ = True
        fig = self._check_figure(cond, k, lo, hi, text if passed else message, passed) if self.draw else None
        t = None if t is None else float(t)
        if unit is None:
            unit = "ms" if kind == "expect" else signal_unit(cond.signal)
        self.checks.append(Check(kind, text, passed, value, cond.value if limit is None else limit, unit,
                                 margin, t, str(fig) if fig else None, self.index))
        if not passed:
            if fig is not None:
                self.failures.append(fig)
            raise HilAssertionError(message, fig)

    def _check_figure(self, cond: Condition, k: int | None, lo: float, hi: float, title: str,
                      passed: bool) -> Path:
        from rig.figures import check_figure

        label = f"|{cond.signal}|" if cond.absolute else cond.signal
        unit = signal_unit(cond.signal)
        n = len(self.checks) + 1
        path = self.out_dir / (f"check_{n}.png" if passed else f"failure_{n}.png")
        return check_figure(path, self.t, self._cond_signal(cond), label, unit, cond.value, (lo, hi), k,
                            self.fault_spans, self.signal("fw_state"), title, passed)


def _split_abs(name: str) -> tuple[bool, str]:
    __tracebackhide__ = True
    if not isinstance(name, str):
        raise HilUsageError(f"signal {name!r}: expected a signal name, e.g. 'q1' or '|q1|'")
    s = name.strip()
    if s.startswith("|") != s.endswith("|") or (s.startswith("|") and len(s) < 3):
        raise HilUsageError(f"signal {name!r}: unbalanced |…|; write |name| for its magnitude or name")
    absolute = s.startswith("|")
    return absolute, (s[1:-1] if absolute else s).strip()


def _signal_array(ticks: np.ndarray, base: str) -> np.ndarray:
    __tracebackhide__ = True
    from rig.conditions import signal_array

    try:
        return signal_array(ticks, base)
    except ConditionError as err:
        raise HilUsageError(f"{err} (docs/hil-api.md)") from None


def _condition(text: str, where: str, n_joints: int | None = None) -> Condition:
    __tracebackhide__ = True
    try:
        return parse_condition(text, n_joints)
    except ConditionError as err:
        raise HilUsageError(f"{where}: {err}") from None


def _duration(value: str | float, what: str) -> float:
    """A time: a number of seconds or text like '5ms'; finite and >= 0 (a NaN deadline would pass
    every reaction, a negative one fail every reaction as if it were late)."""
    __tracebackhide__ = True
    if isinstance(value, bool) or not isinstance(value, str | int | float | np.floating):
        raise HilUsageError(f"{what}={value!r}: expected a time: '5ms', '0.2s' or a number of seconds")
    if not isinstance(value, str):
        if not math.isfinite(value) or value < 0:
            raise HilUsageError(f"{what}={value!r}: expected a finite time >= 0 ('5ms', or seconds)")
        return float(value)
    try:
        return parse_duration(value, what)
    except ConditionError as err:
        raise HilUsageError(f"{what}={value!r}: {err}") from None


def _span(lo: float, hi: float) -> str:
    return f"{lo:g} s-{hi:g} s"


# -- arguments through the scenario language's validators ---------------------------------
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float | np.floating):
        f = float(v)
        return "nan" if math.isnan(f) else ("inf" if f > 0 else "-inf") if math.isinf(f) else repr(f)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v))


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


def _fault_table(i: int, f: Fault | str) -> dict[str, Any]:
    __tracebackhide__ = True
    if isinstance(f, Fault):
        table: dict[str, Any] = {"spec": f.spec}
        if f.schedule.when is not None:
            table["when"] = f.schedule.when.text
        if f.optional:
            table["optional"] = True
        return table
    if isinstance(f, str):
        return {"spec": f}
    raise HilUsageError(f"hil.run(faults[{i}]): expected a string like 'pot1:open@2s' or hil.fault(...), "
                        f"got {f!r}")


def validated_overrides(*, duration: float | None, seed: int | None, controller: str | None,
                        preset: str | None, params: dict[str, float] | None, base: Scenario,
                        faults: Sequence[Fault | str], patient: FixtureConfig | None,
                        phantom: FixtureConfig | None) -> Scenario:
    """A scenario made of only what ``hil.run`` was given, parsed by rig/scenario.py's own
    validators; its errors are reworded to name ``hil.run``'s argument."""
    __tracebackhide__ = True
    names: dict[str, str] = {"scenario.duration": "duration=", "scenario.seed": "seed=",
                             "controller.name": "controller=", "controller.preset": "preset=",
                             "controller.params": "params="}
    lines = ["[scenario]", f"duration = {_toml_value(duration if duration is not None else 1.0)}",
             f"seed = {_toml_value(seed if seed is not None else 0)}", "[controller]"]
    cname = controller if controller is not None else base.controller.name
    lines.append(f"name = {_toml_value(cname)}")
    if preset is not None:
        lines.append(f"preset = {_toml_value(preset)}")
    else:
        from rig.presets import PRESETS

        if base.controller.preset in PRESETS.get(str(cname), {}):
            lines.append(f"preset = {_toml_value(base.controller.preset)}")
    if params:
        if not isinstance(params, dict):
            raise HilUsageError(f"params={params!r}: expected a dict of firmware parameters, NAME: number")
        lines.append("[controller.params]")
        lines += [f"{_toml_key(str(k))} = {_toml_value(v)}" for k, v in params.items()]
    fixtures: list[FixtureConfig] = []
    for arg, fx in (("phantom=", phantom), ("patient=", patient)):
        if fx is None:
            continue
        if not isinstance(fx, FixtureConfig):
            raise HilUsageError(f"{arg} expected hil.{arg[:-1]}(...) or hil.patient_force(...), got {fx!r}")
        names[f"fixtures[{len(fixtures)}]"] = arg
        fixtures.append(fx)
    for fx in fixtures:
        lines += ["[[fixtures]]", f"type = {_toml_value(fx.type)}"]
        lines += [f"{_toml_key(str(k))} = {_toml_value(v)}" for k, v in fx.params.items() if v is not None]
    for i, f in enumerate(faults):
        names[f"faults[{i}]"] = f"faults[{i}]"
        lines.append("[[faults]]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in _fault_table(i, f).items()]
    with tempfile.TemporaryDirectory(prefix="hil-run-") as tmp:
        path = Path(tmp) / "hil-run.toml"
        path.write_text("\n".join(lines) + "\n")
        try:  # against the run's own device: its joints name the faults' targets and signals
            return load_scenario(path, profile=base.profile)
        except ScenarioError as err:
            text = str(err).removeprefix(f"{path}: ")
            label = "hil.run"
            for dotted, arg in sorted(names.items(), key=lambda kv: -len(kv[0])):
                if text.startswith(dotted):
                    rest = text[len(dotted):]
                    label = f"hil.run({arg}…)" if arg.endswith("=") else f"hil.run({arg})"
                    text = rest[1:] if rest.startswith(".") else rest.removeprefix(": ")
                    break
            raise HilUsageError(f"{label}: {text}") from None


def describe_fixture(fx: FixtureConfig) -> str:
    p = fx.params
    if fx.type == "patient_push":
        return (f"push K={p.get('stiffness', '?')} N/m from {p.get('start', '?')} s "
                f"(rise {p.get('rise', '?')} s, hold {p.get('hold', '?')} s)")
    if fx.type == "patient_force":
        rest = ", ".join(f"{k}={v}" for k, v in p.items() if k not in ("profile", "amplitude"))
        return f"{p.get('profile')} {p.get('amplitude')} N" + (f" ({rest})" if rest else "")
    if fx.type == "spring_phantom":
        return "phantom" + (f" K={p['stiffness']} N/m" if "stiffness" in p else "")
    return fx.type


class Hil:
    """Runs scenarios for one test; made by the ``hil`` fixture.

    Parameters
    ----------
    out_dir
        Where this test's runs go (one subdirectory each).
    firmware, link
        The target: ``native``/``native-asan``/a path, and a link URL (``pty``
        for a native build, ``serial:///dev/ttyACM0?baud=921600`` for a board).
    figures
        Draw each run's figures and each assertion's figure (default True).
    """

    def __init__(self, out_dir: Path, firmware: str | None = None, link: str = "pty",
                 figures: bool = True) -> None:
        self.out_dir = Path(out_dir)
        self.firmware = firmware
        self.link = link
        self.figures = figures
        self.results: list[HilResult] = []

    def __repr__(self) -> str:
        return (f"<Hil {self.out_dir.name} firmware={self.firmware or 'native'} link={self.link} "
                f"runs={len(self.results)}>")

    # -- factories ------------------------------------------------------------------
    @staticmethod
    def fault(spec: str, when: str | None = None, optional: bool = False) -> Fault:
        """A fault, e.g. ``hil.fault("pot1:open@2s")`` or ``hil.fault("pot1:open", when="|q1| > 10deg")``."""
        __tracebackhide__ = True
        from rig.faults import FaultError

        try:
            # the grammar only: hil.run checks the targets and signals against the run's device
            # (its joint count), as for a fault written in the scenario
            return parse_fault(spec, parse_condition(when, ANY_JOINTS) if when is not None else None,
                               optional, ANY_JOINTS)
        except (FaultError, ConditionError) as err:
            raise HilUsageError(str(err)) from None

    @staticmethod
    def phantom(stiffness: float | None = None, pretension: float | None = None) -> FixtureConfig:
        """The spring phantom under the head: stiffness in N/m, pretension (the stretch the spring
        is held at in the neutral posture) in m; defaults: the device profile's (docs/phantom.md)."""
        params = {k: v for k, v in (("stiffness", stiffness), ("pretension", pretension)) if v is not None}
        return FixtureConfig("spring_phantom", params)

    @staticmethod
    def patient(stiffness: float = 100.0, start: float = 2.0, rise: float = 2.0, hold: float = 5.0,
                fall: float = 0.1) -> FixtureConfig:
        """[GV2019]'s resisting patient f = a(t) K_st (p_s - p): stiffness in N/m at the head's
        centre, pushing from ``start`` s, ramping over ``rise`` s, held ``hold`` s, released over
        ``fall`` s."""
        return FixtureConfig("patient_push", {"stiffness": stiffness, "start": start, "rise": rise,
                                              "hold": hold, "fall": fall})

    @staticmethod
    def patient_force(profile: str, amplitude: float, **params: float) -> FixtureConfig:
        """A scripted patient force (N): step, ramp, push, hold_release, tremor, spasm or ou."""
        return FixtureConfig("patient_force", {"profile": profile, "amplitude": amplitude, **params})

    # -- running ----------------------------------------------------------------------
    def scenario(self, scenario: str | Path | Scenario | None = None) -> Scenario:
        __tracebackhide__ = True
        if isinstance(scenario, Scenario):
            return copy.deepcopy(scenario)
        if scenario is not None and not isinstance(scenario, str | Path):
            raise HilUsageError(f"hil.run(scenario={scenario!r:.60}): expected a scenario name, a path to a "
                                ".toml or a loaded Scenario")
        try:
            return load_scenario(scenario if scenario is not None else DEFAULT_SCENARIO)
        except ScenarioError as err:
            raise HilUsageError(str(err)) from None

    def run(self, scenario: str | Path | Scenario | None = None, *, seed: int | None = None,
            duration: float | None = None, timeout: float | None = None,
            faults: Sequence[Fault | str] | Fault | str | None = None,
            patient: FixtureConfig | None = None, phantom: FixtureConfig | None = None,
            controller: str | None = None, preset: str | None = None,
            params: dict[str, float] | None = None, check: bool = True,
            criteria: bool = False) -> HilResult:
        """One closed-loop run; docs/hil-api.md lists every argument with its default and unit.

        ``check``: fail when the run cannot be trusted (it crashed or stopped short, a fault never
        became active or took effect, protocol violations the scenario does not allow);
        ``criteria``: also fail when the scenario's own ``[pass]`` and ``[[criteria]]`` fail (by
        default they are reported, and the test's assertions decide)."""
        __tracebackhide__ = True
        sc = self.scenario(scenario)
        if duration is not None and timeout is not None and duration != timeout:
            raise HilUsageError(f"hil.run: duration={duration} and timeout={timeout} disagree; "
                                "give one (timeout is an alias of duration)")
        length = duration if duration is not None else timeout
        if isinstance(faults, str | Fault):
            faults = [faults]
        if faults is not None and not isinstance(faults, Sequence):
            raise HilUsageError(f"hil.run(faults=…): expected a list of strings like 'pot1:open@2s', "
                                f"got {faults!r}")
        v = validated_overrides(duration=length, seed=seed, controller=controller, preset=preset,
                                params=params, base=sc, faults=list(faults or []), patient=patient,
                                phantom=phantom)
        if seed is not None:
            sc.seed = v.seed
        if length is not None:
            sc.duration = v.duration
        if controller is not None or preset is not None:
            sc.controller.name, sc.controller.preset = v.controller.name, v.controller.preset
        sc.controller.params.update(v.controller.params)
        for fx in v.fixtures:
            if fx.type == "spring_phantom":
                sc.fixtures = [f for f in sc.fixtures if f.type != "spring_phantom"]
            sc.fixtures.append(fx)
        if not criteria:  # not asked for: those naming a signal this controller does not report go
            sc.criteria = [c for c in sc.criteria
                           if not any(unreported(sc.controller.name, n) for n in signals_named(c))]
        index = len(self.results) + 1
        out = self.out_dir / f"run{index}"
        try:
            runner = Run(sc, out, firmware=self.firmware, link=self.link, faults=v.faults)
        except ScenarioError as err:
            raise HilUsageError(f"hil.run: {err}") from None
        res = runner.execute()
        d = res.as_dict()
        trust = copy.copy(sc)
        trust.max_rmse_deg, trust.criteria = None, []
        _, untrusted = judge(trust, ticks_done=res.ticks, dt=1.0 / sc.tick_rate_hz, error=res.error,
                             metrics=res.metrics, faults=getattr(runner, "fault_set", None),
                             monitor=getattr(runner, "monitor", None), criteria=[])
        scenario_failures = [w for w in res.failures if w not in untrusted]
        all_faults = [*sc.faults, *v.faults]
        spans = _fault_spans(all_faults, d.get("faults", []))
        config = {"scenario": sc.name, "controller": sc.controller.name, "preset": sc.controller.preset,
                  "params": dict(sc.controller.params), "seed": sc.seed, "duration_s": sc.duration,
                  "faults": [f.spec + (f" when {f.schedule.when.text}" if f.schedule.when else "")
                             for f in all_faults],
                  "patient": "; ".join(describe_fixture(f) for f in sc.fixtures
                                       if f.type != "spring_phantom"),
                  "phantom": "; ".join(describe_fixture(f) for f in sc.fixtures
                                       if f.type == "spring_phantom")}
        figures: list[Path] = []
        if self.figures and res.log.exists():
            from rig.figures import write_figures

            lg = read_log(res.log)
            if len(lg):
                patient_or_impedance = bool(config["patient"]) or bool(np.any(lg.ticks["f_hat"]))
                figures = write_figures(lg, out, run_title(index, config), faults=spans,
                                        patient=patient_or_impedance, link=True)
        d["figures"] = [str(f) for f in figures]
        result = HilResult(metrics=d, log=res.log, out_dir=out, figures=figures, config=config,
                           fault_spans=spans, index=index, draw=self.figures)
        self.results.append(result)
        fig = figures[0] if figures else None
        if check and untrusted:
            raise HilAssertionError(f"run {index} cannot be trusted: " + "; ".join(untrusted)
                                    + " (hil.run(check=False) returns it anyway)", fig)
        if criteria and scenario_failures:
            raise HilAssertionError(f"run {index} failed the scenario's own pass criteria: "
                                    + "; ".join(scenario_failures)
                                    + " (asked for by hil.run(criteria=True))", fig)
        return result

    def entry(self) -> dict[str, Any]:
        """This test's runs as JSON-ready data, for the report."""
        return {"runs": [{"index": r.index, "config": r.config, "metrics": _jsonable(r.metrics),
                          "figures": [str(f) for f in r.figures], "checks": [asdict(c) for c in r.checks],
                          "link_counters": _link_counters(r), "fault_spans": r.fault_spans}
                         for r in self.results]}


def run_title(index: int, config: dict[str, Any]) -> str:
    """'Run 2: lateral_bending · ASMC/tuned · seed 1 · pot1:open@2s · push K=100 N/m …'."""
    parts = [f"Run {index}: {config.get('scenario')}", f"{config.get('controller')}/{config.get('preset')}",
             f"seed {config.get('seed')}", f"{config.get('duration_s'):g} s"]
    if config.get("faults"):
        parts.append(", ".join(config["faults"]))
    if config.get("patient"):
        parts.append(str(config["patient"]))
    return " · ".join(parts)


def _fault_spans(faults: Sequence[Fault], described: list[dict[str, Any]]
                 ) -> list[tuple[str, float | None, float | None]]:
    out: list[tuple[str, float | None, float | None]] = []
    for i, f in enumerate(faults):
        onset = described[i].get("onset_s") if i < len(described) else None
        out.append((f"fault {i}: {f.spec}", onset, f.schedule.stop))
    return out


def _link_counters(r: HilResult) -> dict[str, int]:
    try:
        tk = r.ticks
    except Exception:
        return {}
    if not len(tk):
        return {}
    last = tk[-1]
    return {k: int(last[k]) for k in ("link_tx_frames", "link_rx_frames", "link_bad_frames", "link_drops",
                                      "fw_bad_frames")}


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if v is None or isinstance(v, str | int | float | bool):
        return v
    return str(v)
