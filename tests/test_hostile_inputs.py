"""A hostile user against the rig's inputs: scenario files, campaign files, the hil API, profiles.

Each case is an input a user could write from the docs (docs/scenarios.md, docs/campaigns.md,
docs/hil-api.md) that used to crash with a traceback or be accepted in a way that changes the
verdict. Every one must now be refused in one line that names the field and the expected form
(exit code 2 from the CLI, HilUsageError from the API).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import pytest

import rig
from rig.cli import main

ROOT = Path(rig.__file__).resolve().parents[1]
GOOD = (ROOT / "scenarios" / "lateral_bending.toml").read_text()


def crit(body: str) -> Callable[[str], str]:
    return lambda t: t + "\n[[criteria]]\n" + body + "\n"


def fault(body: str) -> Callable[[str], str]:
    return lambda t: t + "\n[[faults]]\n" + body + "\n"


REACT = 'expect = "fw_state == SAFE"\nwithin = "5ms"\n'

#: id -> (edit of lateral_bending.toml, regex the one error line must match)
HOSTILE_SCENARIOS: dict[str, tuple[Callable[[str], str], str]] = {
    # a condition's value that is not a number: a ValueError traceback from float()
    "condition value '1e'": (crit('after = "q1 > 1e"\n' + REACT),
                             r"criteria\[0\]: condition 'q1 > 1e': '1e' is not a number"),
    "condition value '.'": (crit('after = "q1 > ."\n' + REACT), r"criteria\[0\]: condition 'q1 > \.'"),
    "condition value '1.2.3'": (crit('after = "q1 > 1.2.3"\n' + REACT),
                                r"criteria\[0\]: condition 'q1 > 1\.2\.3': '1\.2\.3' is not a number"),
    "when value '1..2'": (fault('spec = "pot1:open"\nwhen = "|q1| > 1..2deg"'),
                          r"faults\[0\]: condition '\|q1\| > 1\.\.2deg': '1\.\.2' is not a number"),
    # 1e999 is inf: a trigger that can never hold, an expectation that always does
    "condition value 1e999 (inf)": (crit('after = "|q1| > 1e999deg"\n' + REACT),
                                    r"criteria\[0\]: condition .*: the value must be finite"),
    "when value -1e999 (-inf)": (fault('spec = "pot1:open"\nwhen = "q1 > -1e999"'),
                                 r"faults\[0\]: condition .*: the value must be finite"),
    # a unit after a state name was ignored
    "a unit after a state": (crit('after = "|q1| > 5deg"\nexpect = "fw_state == SAFEdeg"\nwithin = "5ms"'),
                             r"criteria\[0\]: condition 'fw_state == SAFEdeg': a state takes no unit"),
    # fw_state is 0, 1 or 2: 7 never holds
    "fw_state == 7": (crit('after = "|q1| > 5deg"\nexpect = "fw_state == 7"\nwithin = "5ms"'),
                      r"criteria\[0\]: condition 'fw_state == 7': fw_state is IDLE \(0\), RUN \(1\) or "
                      r"SAFE \(2\)"),
    # an infinite deadline passes every reaction that ever comes
    "within 1e999s (inf)": (crit('after = "|q1| > 5deg"\nexpect = "fw_state == SAFE"\nwithin = "1e999s"'),
                            r"criteria\[0\]: within '1e999s': .*finite"),
    "window stop 1e999s (inf)": (crit('max = "q1"\nbelow = 100\nwindow = "0s-1e999s"'),
                                 r"criteria\[0\]: window stop '1e999s': .*finite"),
    # '|tau_ext1' was read as tau_ext1, signed: max of the signal, not of its magnitude
    "max '|tau_ext1' (unbalanced bars)": (crit('max = "|tau_ext1"\nbelow = 0.2'),
                                          r"criteria\[0\]: max '\|tau_ext1': unbalanced \|…\|"),
    "max 'tau_ext1|' (unbalanced bars)": (crit('max = "tau_ext1|"\nbelow = 0.2'),
                                          r"criteria\[0\]: max 'tau_ext1\|': unbalanced"),
    "max '||tau_ext1||'": (crit('max = "||tau_ext1||"\nbelow = 0.2'),
                           r"criteria\[0\]: max '\|\|tau_ext1\|\|': expected SIGNAL or \|SIGNAL\|"),
    "max of a number": (crit('max = 3\nbelow = 0.2'), r"criteria\[0\]\.max: expected a signal name"),
    # below 0.1 and above 0.2 at once: no value passes, the criterion can only fail
    "below <= above": (crit('max = "|q1|"\nbelow = 0.1\nabove = 0.2'),
                       r"criteria\[0\]: below 0\.1 and above 0\.2: no value is both"),
    "name a table": (crit('name = {a = 1}\nmax = "|q1|"\nbelow = 100'),
                     r"criteria\[0\]\.name: expected a string"),
    "window a list": (crit('max = "|q1|"\nbelow = 100\nwindow = [2, 9]'),
                      r"criteria\[0\]\.window: expected a window like \"2s-9s\""),
    "within a boolean": (crit('after = "|q1| > 5deg"\nexpect = "fw_state == SAFE"\nwithin = true'),
                         r"criteria\[0\]\.within: expected a time like \"5ms\""),
    "after a list": (crit('after = ["fault 0"]\n' + REACT),
                     r"criteria\[0\]\.after: expected a condition or \"fault N\""),
    # 0.0004 s at 1 kHz is 0 ticks: accepted by rig check, a run that tests nothing
    "duration shorter than a tick": (lambda t: t.replace("duration = 20.0", "duration = 0.0004"),
                                     r"scenario\.duration: 0\.0004 s is 0 ticks at 1000 Hz; at least one "
                                     r"tick \(0\.001 s\)"),
    # a C1 control (CSI, U+009B) or a bidi override passed the "no control characters" check and
    # reached the terminal through rig list
    "a C1 control in the description": (lambda t: t.replace('description = "', 'description = "\\u009b2J'),
                                        r"scenario\.description: expected one line of text"),
    "a bidi override in the description": (lambda t: t.replace('description = "', 'description = "\\u202e'),
                                           r"scenario\.description: expected one line of text"),
    # with `when`, the schedule's start was ignored (the condition replaces it) and its stop stayed
    # absolute: "@2s-3s" + when ran from the condition's first tick, not from 2 s
    "when with a schedule": (fault('spec = "pot1:open@2s-3s"\nwhen = "|q1| > 10deg"'),
                             r"faults\[0\]: fault 'pot1:open@2s-3s': a fault that starts when a condition "
                             r"holds takes no @schedule"),
    # rig check accepted what rig run then refused: a PID run does not report f_hat (its column is 0)
    "a criterion on a signal PID does not report": (
        crit('max = "|f_hat1|"\nbelow = 0.2'),
        r"criteria\[0\]: f_hat1 is not reported in this run: .*run it with ASMC or FSMC"),
    "a when on a signal PID does not report": (
        fault('spec = "pot1:open"\nwhen = "w < 0.5"'),
        r"faults\[0\]: when `w < 0\.5`: w is not reported in this run"),
    # an intermittent fault on and off for less than a tick: its pattern was float rounding
    "intermittent on-time under a tick": (fault('spec = "pot1:open@0.1s-0.4s~0.1ms/0.1ms"'),
                                          r"faults\[0\]: fault 'pot1:open@0\.1s-0\.4s~0\.1ms/0\.1ms': its "
                                          r"on-time 0\.0001 s is shorter than a tick "
                                          r"\(0\.001 s at 1000 Hz\)"),
    # a fault's value that is not a number: a ValueError traceback from float()
    "fault value '1.2.3'": (fault('spec = "pot1:offset=1.2.3"'),
                            r"faults\[0\]: fault 'pot1:offset=1\.2\.3': '1\.2\.3' is not a number"),
    "fault value 'e'": (fault('spec = "pot1:offset=e"'), r"faults\[0\]: fault 'pot1:offset=e': 'e' is not"),
    "fault value '-'": (fault('spec = "pot1:offset=-"'), r"faults\[0\]: fault 'pot1:offset=-'"),
    # whole units silently truncated: 1.5 bits ran as 1, a 2.7-tick delay as 2
    "lost_resolution 1.5 bits": (fault('spec = "pot1:lost_resolution=1.5"'),
                                 r"lost_resolution is a whole number of bits, got 1\.5"),
    "delay 2.7 ticks": (fault('spec = "link:delay=2.7"'), r"delay is a whole number of ticks, got 2\.7"),
    "jitter 0.5 ticks": (fault('spec = "link:jitter=1.5"'), r"jitter is a whole number of ticks"),
    "babble 1.5 frames": (fault('spec = "link:babble=1.5"'), r"babble is a whole number of frames/tick"),
    "offset 0.4 counts": (fault('spec = "pot1:offset=0.4"'), r"offset is a whole number of counts"),
}


#: long values are named by their size, never echoed (docs/scenarios.md)
LONG = "q" * 4000
LONG_SCENARIOS: dict[str, tuple[Callable[[str], str], str]] = {
    "a 4000-character condition": (crit(f'after = "{LONG} > 1"\n' + REACT),
                                   r"criteria\[0\]: condition of 4004 characters: unknown signal of 4000"),
    "a 4000-character when": (fault(f'spec = "pot1:open"\nwhen = "|q1| > 1{LONG}"'),
                              r"faults\[0\]: condition of 4008 characters: unit of 4000 characters"),
    "a 4000-character window": (crit(f'max = "q1"\nbelow = 1\nwindow = "{LONG}"'),
                                r"criteria\[0\]: window start of 4000 characters: expected a time"),
    "a 4000-character statistic": (crit(f'max = "{LONG}"\nbelow = 1'),
                                   r"criteria\[0\]: max: unknown signal of 4000 characters"),
    "a 4000-character criterion key": (crit(f'max = "q1"\nbelow = 1\n{LONG} = 1'),
                                       r"criteria\[0\]: unknown key of 4000 characters"),
}


@pytest.mark.parametrize("case", list(LONG_SCENARIOS))
def test_a_long_value_is_not_echoed(tmp_path: Path, case: str, capsys: pytest.CaptureFixture[str]) -> None:
    edit, match = LONG_SCENARIOS[case]
    f = tmp_path / "s.toml"
    f.write_text(edit(GOOD))
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert len(err) < 1200 and err.count("\n") == 1, f"{len(err)} characters: {err[:300]}"
    assert re.search(match, err), err[:500]


@pytest.mark.parametrize("case", list(HOSTILE_SCENARIOS))
def test_rig_check_refuses_a_hostile_scenario_in_one_line(tmp_path: Path, case: str,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    edit, match = HOSTILE_SCENARIOS[case]
    text = edit(GOOD)
    f = tmp_path / "s.toml"
    f.write_text(text)
    code = main(["check", str(f)])
    err = capsys.readouterr().err
    assert code == 2, err[:500]
    assert err.count("\n") == 1 and "Traceback" not in err, err[:500]
    assert re.search(match, err), err[:500]


def test_run_fault_under_a_tick_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run", "--duration", "0.5", "--fault", "link:drop@0.1s-0.4s~1ms/0.5ms", "--out",
                 str(tmp_path / "o"), "--no-figures"])
    err = capsys.readouterr().err
    assert code == 2 and "--fault 1: fault 'link:drop@0.1s-0.4s~1ms/0.5ms': its off-time 0.0005 s is " \
                         "shorter than a tick" in err, err[:500]


def test_run_duration_shorter_than_a_tick_is_refused(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run", "--duration", "0.0004", "--out", str(tmp_path / "o"), "--no-figures"])
    err = capsys.readouterr().err
    assert code == 2 and "--duration: 0.0004 s is 0 ticks at 1000 Hz" in err, err[:500]
    assert not (tmp_path / "o" / "run.mcap").exists()


#: still accepted: the forms the docs show
FINE_SCENARIOS = {
    "a description in any script": lambda t: t.replace('description = "', 'description = "ünïcödé 頸部 '),
    "a state by number": crit('after = "|q1| > 5deg"\nexpect = "fw_state == 2"\nwithin = "5ms"'),
    "within as a number of seconds": crit('after = "|q1| > 5deg"\nexpect = "fw_state == SAFE"\n'
                                          'within = 0.005'),
    "window as a start number": crit('max = "|q1|"\nbelow = 100\nwindow = 2'),
    "below and above, a band": crit('max = "|q1|"\nbelow = 30\nabove = 1'),
    "an exponent": crit('after = "|q1| > 1e1deg"\n' + REACT),
    "integral fault values": fault('spec = "link:delay=3"'),
    "an integral float": fault('spec = "pot1:lost_resolution=2.0"'),
    "a fractional drift": fault('spec = "pot1:drift=0.5@1s"'),
}


@pytest.mark.parametrize("case", list(FINE_SCENARIOS))
def test_rig_check_still_accepts_what_the_docs_show(tmp_path: Path, case: str,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    f = tmp_path / "s.toml"
    f.write_text(FINE_SCENARIOS[case](GOOD))
    assert main(["check", str(f)]) == 0, capsys.readouterr().err


def test_a_criterion_with_unbalanced_bars_is_not_read_as_signed() -> None:
    """The statistic's signal goes through the condition grammar's own rule for |…|."""
    from rig.criteria import CriterionError, parse_criterion

    c = parse_criterion({"max": " | tau_ext1 | ", "below": 0.2}, 0, 0)
    assert c.absolute and c.signal == "tau_ext1"  # type: ignore[union-attr]
    with pytest.raises(CriterionError, match="unbalanced"):
        parse_criterion({"min": "|q1", "above": 0.0}, 0, 0)


def test_a_fault_value_is_checked_in_python_too() -> None:
    from rig.faults import FaultError, parse_fault

    with pytest.raises(FaultError, match="is not a number"):
        parse_fault("pot1:offset=1.2.3")
    with pytest.raises(FaultError, match="whole number of ticks"):
        parse_fault("link:delay=2.5")
    assert parse_fault("link:delay=2.0").value == 2.0


def test_durations_are_finite() -> None:
    from rig.conditions import ConditionError, parse_duration

    with pytest.raises(ConditionError, match="finite"):
        parse_duration("1e400ms")
    assert math.isclose(parse_duration("250ms"), 0.25)


# -- device profiles: rig run --profile PATH ----------------------------------------------------

PROFILE = (ROOT / "virtual_device" / "profiles" / "cervical_orthosis.toml").read_text()


def profile_with(key: str, value: str) -> str:
    """The cervical profile with ``key``'s value replaced (a number or a [list])."""
    pat = re.compile(rf"^({re.escape(key)} = {{ value = )(\[[^\]]*\]|[^,]+?)(, unit)", re.M)
    out, n = pat.subn(lambda m: m.group(1) + value + m.group(3), PROFILE, count=1)
    assert n == 1, key
    return out


#: (key, value) -> what the one error line says; each used to run (or to blame initial.q_deg)
HOSTILE_PROFILES: dict[str, tuple[str, str, str]] = {
    # an efficiency above 1 makes torque from nothing
    "efficiency 2": ("efficiency", "2.0", r"motor\.efficiency: expected a number > 0 and <= 1, got 2"),
    "divider 1.5": ("divider", "1.5", r"current_sensor\.divider: expected a number > 0 and <= 1"),
    "head_mass_fraction 3": ("head_mass_fraction", "3.0", r"patient\.head_mass_fraction: expected a number"),
    # SENSOR carries 12-bit counts: a 16-bit ADC's codes do not fit the wire
    "16 ADC bits": ("bits", "16", r"adc\.bits: expected an integer from 1 to 12 \(SENSOR\.adc_pot1"),
    "2.5 gear stages": ("gear_stages", "2.5", r"motor\.gear_stages: expected an integer from 1"),
    # a NaN end stop or soft limit: the vector was not checked (NaN soft limits reach the firmware)
    "q1 end stops with nan": ("q1_limits", "[nan, 45.0]", r"geometry\.q1_limits: expected a list of 2 "
                                                         r"finite numbers"),
    "soft limits with nan": ("q1_soft_limits", "[-40.0, nan]", r"firmware\.q1_soft_limits: expected a list "
                                                               r"of 2 finite numbers"),
    # reversed end stops were reported as initial.q_deg outside the joint range
    "reversed end stops": ("q1_limits", "[45.0, -45.0]", r"geometry\.q1_limits: expected \[low, high\] with "
                                                         r"low < high, got \[45\.0, -45\.0\]"),
    # soft limits beyond the end stops: SR-5 could never trip
    "soft limits beyond the end stops": ("q2_soft_limits", "[-60.0, 45.0]",
                                         r"firmware\.q2_soft_limits: \[-60\.0, 45\.0\] reaches beyond "
                                         r"the end "
                                         r"stops geometry\.q2_limits \[-50\.0, 50\.0\]"),
}


@pytest.mark.parametrize("case", list(HOSTILE_PROFILES))
def test_a_hostile_profile_is_refused_before_the_run(tmp_path: Path, case: str,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    key, value, match = HOSTILE_PROFILES[case]
    prof = tmp_path / "p.toml"
    prof.write_text(profile_with(key, value))
    code = main(["run", "--profile", str(prof), "--duration", "0.2", "--firmware", "inproc",
                 "--out", str(tmp_path / "o"), "--no-figures", "--json"])
    err = capsys.readouterr().err
    assert code == 2, err[:500]
    lines = [ln for ln in err.splitlines() if ln.startswith("rig: error:")]
    assert len(lines) == 1 and lines[0].startswith("rig: error: --profile: "), err[:500]
    assert re.search(match, lines[0]), lines[0]
    assert not (tmp_path / "o" / "run.mcap").exists()


def test_the_bundled_profile_passes_the_profile_checks() -> None:
    from rig.scenario import check_profile
    from virtual_device import load_profile

    check_profile("cervical_orthosis", load_profile())


# -- campaign files: rig campaign FILE.toml -------------------------------------------------------

CAMP = """[campaign]
name = "hostile"
scenario = "lateral_bending"
unset = ["pass.max_rmse_deg"]
{campaign}
[set]
scenario.duration = 0.2
{axes}
"""
FAULT_AXIS = '[[axis]]\nfaults = [{{spec = "pot1:open", expect = "SR-1"{extra}}}]\nonsets = [0.1]\n{more}'
KP_AXIS = '[[axis]]\nfield = "controller.params.KP1"\n{body}\n'


def camp_text(campaign: str = "", axes: str = "") -> str:
    return CAMP.format(campaign=campaign, axes=axes)


#: id -> (campaign file text, regex the one error line must match); none of them may start a run
HOSTILE_CAMPAIGNS: dict[str, tuple[str | bytes, str]] = {
    # a UnicodeDecodeError traceback
    "invalid UTF-8": (camp_text().encode() + b"# \xe9\n", r"c\.toml: not UTF-8: byte 0xe9 at line \d+"),
    # the default output folder is runs/campaigns/<name>: a name climbed out of it
    "a name that climbs out": (camp_text().replace('name = "hostile"', 'name = "../../x"'),
                               r"campaign\.name: expected a name"),
    "an empty name": (camp_text().replace('name = "hostile"', 'name = ""'),
                      r"campaign\.name: expected a name"),
    "a description table": (camp_text(campaign="description = {a = 1}"),
                            r"campaign\.description: expected one line of text"),
    # a NaN deadline passed every reaction (x > nan is false); an infinite one every reaction that came
    "within_ms nan": (camp_text(axes=FAULT_AXIS.format(extra=", within_ms = nan", more="")),
                      r"axis\[0\]\.faults\[0\]\.within_ms: expected a deadline in ms \(> 0, finite\), "
                      r"got nan"),
    "within_ms inf": (camp_text(axes=FAULT_AXIS.format(extra=", within_ms = inf", more="")),
                      r"axis\[0\]\.faults\[0\]\.within_ms: expected a deadline in ms"),
    # a NaN wall-clock limit never fires (now - t0 > nan is false): a hung run is never killed
    "timeout_s nan": (camp_text(campaign="timeout_s = nan"),
                      r"campaign\.timeout_s: expected a wall-clock limit"),
    "timeout_s inf": (camp_text(campaign="timeout_s = inf"),
                      r"campaign\.timeout_s: expected a wall-clock limit"),
    "onset inf": (camp_text(axes=FAULT_AXIS.format(extra="", more="").replace("[0.1]", "[inf]")),
                  r"axis\[0\]\.onsets: expected a non-empty list of onset times \(s, >= 0, finite\)"),
    "length nan": (camp_text(axes=FAULT_AXIS.format(extra=", length = nan", more="")),
                   r"axis\[0\]\.faults\[0\]\.length: expected the fault's length in s \(> 0, finite\)"),
    # ValueError traceback when the run's scenario was written
    "after inf": (camp_text(axes=FAULT_AXIS.format(extra="", more="after = inf\n")),
                  r"axis\[0\]\.after: expected seconds of run after the onset \(> 0, finite\)"),
    "values with nan": (camp_text(axes=KP_AXIS.format(body="values = [1.0, nan]")),
                        r"axis\[0\]\.values\[1\]: expected a finite number, got nan"),
    # a ValueError traceback when the run's scenario was written
    "a date as a value": (camp_text(axes=KP_AXIS.format(body="values = [1979-05-27]")),
                          r"axis\[0\]\.values\[0\]: expected a number, a string, a boolean, a list or a "
                          r"table, got datetime\.date\(1979, 5, 27\)"),
    "a time in set": (camp_text().replace("scenario.duration = 0.2", "scenario.duration = 07:32:00"),
                      r"set\.scenario\.duration: expected a number, a string"),
    "choice with nan": (camp_text(axes=KP_AXIS.format(body="choice = [1.0, nan]\ncount = 2")),
                        r"axis\[0\]\.choice\[1\]: expected a finite number, got nan"),
    "set with inf": (camp_text().replace("scenario.duration = 0.2", "scenario.duration = inf"),
                     r"set\.scenario\.duration: expected a finite number, got inf"),
    # OverflowError from numpy
    "uniform to inf": (camp_text(axes=KP_AXIS.format(body="uniform = [0, inf]\ncount = 2")),
                       r"axis\[0\]\.uniform: expected \[low, high\] .*finite"),
    "uniform over the float range": (
        camp_text(axes=KP_AXIS.format(body="uniform = [-1.7e308, 1.7e308]\ncount = 2")),
        r"axis\[0\]\.uniform: expected \[low, high\] .*finite"),
    # MemoryError (745 GiB) / a grid that took 11 GB before the first run
    "count 1e11": (camp_text(axes=KP_AXIS.format(body="uniform = [0, 1]\ncount = 100000000000")),
                   r"axis\[0\]\.count: a random axis needs count = N \(1 to 100000\)"),
    "a grid of 120 000 runs": (
        camp_text(axes=KP_AXIS.format(body="uniform = [1, 5]\ncount = 400")
                  + '[[axis]]\nfield = "controller.params.KD1"\nuniform = [0.01, 0.1]\ncount = 300\n'),
        r"expands to 120000 runs \(KP1 400 x KD1 300\); at most 100000"),
    # a typo in unset left the limit in place, silently
    "unset a field the base lacks": (camp_text().replace('"pass.max_rmse_deg"', '"pass.max_rmse"'),
                                     r"campaign\.unset\[0\]: 'pass\.max_rmse' is not a field of the base "
                                     r"scenario"),
    # two patients with one name had one id: the second never ran
    "two patients named alike": (
        camp_text(axes='[[axis]]\npatients = [{name = "a", type = "patient"}, '
                       '{name = "a", type = "patient", posture = "relaxed"}]\n'),
        r"axis\[0\]\.patients\[1\]: the name 'a' is taken by patients\[0\]"),
    "the same fault twice": (
        camp_text(axes='[[axis]]\nfaults = [{spec = "pot1:open", expect = "SR-1"}, '
                       '{spec = "pot1:open", expect = "none"}]\nonsets = [0.1]\n'),
        r"axis\[0\]\.faults\[1\]: 'pot1:open' is already faults\[0\]"),
    # the field was ignored: the faults took the axis
    "an axis with a field and faults": (
        camp_text(axes='[[axis]]\nfield = "controller.params.KP1"\nvalues = [1.0]\nfaults = ["pot1:open"]\n'),
        r"axis\[0\]: give one of field, faults, patients; got field, faults"),
    "expect an empty list": (camp_text(axes=FAULT_AXIS.format(extra="", more="").replace(
        'expect = "SR-1"', "expect = []")), r"axis\[0\]\.faults\[0\]\.expect: expected an SR name"),
    "expect rig with an SR": (camp_text(axes=FAULT_AXIS.format(extra="", more="").replace(
        'expect = "SR-1"', 'expect = ["rig", "SR-1"]')), r"'rig' stands alone"),
}


def test_a_base_scenario_that_is_not_utf8_is_one_line(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "base.toml").write_bytes(GOOD.encode().replace(b"The default", b"Th\xe9 default"))
    f = tmp_path / "c.toml"
    f.write_text(camp_text().replace('scenario = "lateral_bending"', 'scenario = "base.toml"'))
    code = main(["campaign", str(f), "--workers", "1", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err[:500]
    assert "campaign.scenario: " in err and "not UTF-8" in err, err[:500]


@pytest.mark.parametrize("case", list(HOSTILE_CAMPAIGNS))
def test_rig_campaign_refuses_a_hostile_file_in_one_line(tmp_path: Path, case: str,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    text, match = HOSTILE_CAMPAIGNS[case]
    f = tmp_path / "c.toml"
    if isinstance(text, bytes):
        f.write_bytes(text)
    else:
        f.write_text(text)
    code = main(["campaign", str(f), "--workers", "1", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2, err[:500]
    assert err.count("\n") == 1 and "Traceback" not in err, err[:500]
    assert re.search(match, err), err[:500]
    assert not (tmp_path / "out" / "results.parquet").exists()


def _one_run_campaign(tmp_path: Path, name: str, seed: int) -> Path:
    f = tmp_path / f"{name}.toml"
    f.write_text(camp_text(campaign=f"seeds = [{seed}]").replace('name = "hostile"', f'name = "{name}"'))
    return f


def test_resume_refuses_another_campaigns_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--resume on a folder of another campaign mixed its rows into this one's verdict."""
    out = tmp_path / "out"
    assert main(["campaign", str(_one_run_campaign(tmp_path, "first", 1)), "--workers", "1",
                 "--out", str(out)]) == 0
    capsys.readouterr()
    before = (out / "results.parquet").read_bytes()
    code = main(["campaign", str(_one_run_campaign(tmp_path, "second", 2)), "--workers", "1",
                 "--out", str(out), "--resume"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err[:500]
    assert "holds the campaign 'first', not 'second'" in err, err[:500]
    assert (out / "results.parquet").read_bytes() == before


def test_resume_refuses_rows_that_are_not_runs_of_the_campaign(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    from rig.campaign.table import write_table

    out = tmp_path / "out"
    out.mkdir()
    write_table(out, [{"id": "0123456789ab", "verdict": "pass"}])
    code = main(["campaign", str(_one_run_campaign(tmp_path, "c", 1)), "--workers", "1", "--out", str(out),
                 "--resume"])
    err = capsys.readouterr().err
    assert code == 2 and "1 row is not a run of this campaign (id 0123456789ab)" in err, err[:500]


def test_resume_refuses_a_table_without_ids(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = tmp_path / "out"
    out.mkdir()
    pq.write_table(pa.table({"x": [1, 2]}), out / "results.parquet")
    code = main(["campaign", str(_one_run_campaign(tmp_path, "c", 1)), "--workers", "1", "--out", str(out),
                 "--resume"])
    err = capsys.readouterr().err
    assert code == 2 and "not a results table: it has no id and verdict columns" in err, err[:500]


def test_a_table_that_is_a_folder_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out"
    (out / "results.parquet").mkdir(parents=True)
    code = main(["campaign", str(_one_run_campaign(tmp_path, "c", 1)), "--workers", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "results.parquet: not a file" in err, err[:500]


@pytest.mark.parametrize(("flags", "expect"), [
    (["--sample", "1", "--seed", "-1"], "--seed: expected an integer >= 0"),
    (["--out", "/dev/null"], "--out /dev/null: it is a file, not a folder"),
])
def test_campaign_flags_are_one_line(tmp_path: Path, flags: list[str], expect: str,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    f = _one_run_campaign(tmp_path, "c", 1)
    out = ["--out", str(tmp_path / "out")] if "--out" not in flags else []
    code = main(["campaign", str(f), "--workers", "1", *out, *flags])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and expect in err, err[:500]


def test_a_sample_larger_than_the_campaign_says_so(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    f = _one_run_campaign(tmp_path, "c", 1)
    assert main(["campaign", str(f), "--workers", "1", "--out", str(tmp_path / "out"), "--sample", "5"]) == 0
    err = capsys.readouterr().err
    assert "--sample 5: the campaign has 1 run; running all of it" in err, err[:500]


# -- the hil API (docs/hil-api.md) ------------------------------------------------------------------

@pytest.fixture(scope="module")
def hil_result(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """0.5 s of the default therapy on the in-process tier; pot1 opens at 0.3 s."""
    from rig.hil import Hil

    h = Hil(tmp_path_factory.mktemp("hil"), firmware="inproc", figures=False)
    return h.run("lateral_bending", duration=0.5, faults=["pot1:open@0.3s"])


#: call on the result -> what the HilUsageError says; each used to pass, or raise something else
HOSTILE_HIL_CALLS: dict[str, tuple[Callable[..., object], str]] = {
    # a NaN deadline: delay > nan is false, so every reaction "met" it
    "within nan": (lambda r: r.expect("fw_state == SAFE", after="fault 0", within=float("nan")),
                   r"within=nan: expected a finite time >= 0"),
    "within inf": (lambda r: r.expect("fw_state == SAFE", after="fault 0", within=float("inf")),
                   r"within=inf: expected a finite time >= 0"),
    # a negative deadline failed as an assertion, as if the firmware were late
    "within -1": (lambda r: r.expect("fw_state == SAFE", after="fault 0", within=-1),
                  r"within=-1: expected a finite time >= 0"),
    "within True": (lambda r: r.expect("fw_state == SAFE", after="fault 0", within=True),
                    r"within=True: expected a time"),
    # no joint: nothing checked, and it passed
    "assert_rmse over no joint": (
        lambda r: r.assert_rmse(1.0, joints=()),
        r"joints=\(\): name one or more of the device.s joints 1\.\.2, or leave it out"),
    "assert_rmse nan": (lambda r: r.assert_rmse(float("nan")),
                        r"assert_rmse\(max_deg=nan\): expected a finite number of degrees > 0"),
    "assert_rmse -1": (lambda r: r.assert_rmse(-1), r"assert_rmse\(max_deg=-1\): expected a finite number"),
    "assert_rmse '1deg'": (lambda r: r.assert_rmse("1deg"), r"assert_rmse\(max_deg='1deg'\)"),
    # True was the limit 1.0; None a TypeError
    "below True": (lambda r: r.assert_max("|q1|", below=True),
                   r"assert_max\(below=True\): expected a number, a quantity like '1deg'"),
    "below None": (lambda r: r.assert_max("|q1|", below=None), r"assert_max\(below=None\)"),
    # after= took text only: a number (a time expect returned) was a TypeError from re
    "after nan": (lambda r: r.expect("fw_state == SAFE", after=float("nan")),
                  r"after=nan: expected a finite time >= 0"),
    "after a list": (lambda r: r.expect("fw_state == SAFE", after=["fault 0"]),
                     r"after=\['fault 0'\]: expected None, 'fault N', a time or a condition"),
    # '|q1' was the signed q1
    "signal '|q1'": (lambda r: r.signal("|q1"), r"signal '\|q1': unbalanced \|…\|"),
    # a ValueError from float()
    "window ('a', 0.2)": (lambda r: r.assert_max("|q1|", below=100, window=("a", 0.2)),
                          r"window=\('a', 0\.2\): expected a \(start_s, stop_s\) pair of finite numbers"),
    "window (nan, 0.2)": (lambda r: r.assert_max("|q1|", below=100, window=(float("nan"), 0.2)),
                          r"window=\(nan, 0\.2\): expected a \(start_s, stop_s\) pair of finite numbers"),
}


@pytest.mark.parametrize("case", list(HOSTILE_HIL_CALLS))
def test_hostile_hil_calls_are_usage_errors(hil_result, case: str) -> None:  # type: ignore[no-untyped-def]
    from rig.hil import HilUsageError

    call, match = HOSTILE_HIL_CALLS[case]
    hil_result.checks.clear()
    with pytest.raises(HilUsageError, match=match):
        call(hil_result)


def test_the_documented_hil_calls_still_work(hil_result) -> None:  # type: ignore[no-untyped-def]
    r = hil_result
    r.checks.clear()
    t_safe = r.expect("fw_state == SAFE", after="fault 0", within="5ms")
    assert 0.3 <= t_safe <= 0.305
    assert r.expect("fw_state == SAFE", after="fault 0", within=0.005) == t_safe
    assert r.expect("fw_state == SAFE", after=0.3, within="5ms") == t_safe  # after= a number of seconds
    assert r.assert_reaction(after=0.3, expect="fw_state == SAFE", within="5ms") == pytest.approx(
        (t_safe - 0.3) * 1e3)
    r.assert_holds("enable1 == 0", window=(t_safe, 0.5))
    r.assert_rmse(5.0, joints=[1], window="0s-0.3s")
    r.assert_max("|q1|", below="45deg")
    r.assert_max("fw_state", below="SAFE", window="0s-0.29s")
    r.assert_max("fw_state", below=2, window="0s-0.29s")  # a state by its number
    with pytest.raises(Exception, match="took"):
        r.expect("fw_state == SAFE", after="fault 0", within=0)


def test_a_fault_with_an_empty_when_is_refused() -> None:
    """when="" was taken as no condition: a fault active from the run's start."""
    from rig.hil import Hil, HilUsageError

    with pytest.raises(HilUsageError, match="condition ''"):
        Hil.fault("pot1:open", when="")


@pytest.mark.parametrize(("data", "match"), [
    (PROFILE.encode().replace(b"cervical orthosis", b"cervical orth\xf6sis", 1), r"p\.toml: not UTF-8"),
    (b"[device]\nname = 'x'\n[motor]\nratio = 3\n", r"p\.toml: motor\.ratio: expected \{ value = "),
    (b"[[device]]\n", r"p\.toml: device: expected a table"),
], ids=["latin-1", "a bare number", "an array of tables"])
def test_a_profile_that_is_not_profile_text_is_one_line(tmp_path: Path, data: bytes, match: str,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    prof = tmp_path / "p.toml"
    prof.write_bytes(data)
    code = main(["run", "--profile", str(prof), "--duration", "0.2", "--firmware", "inproc",
                 "--out", str(tmp_path / "o"), "--no-figures"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err[:500]
    assert re.search(match, err), err[:500]


def test_more_workers_than_cpus_is_warned(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Oversubscribed lockstep runs slow each other past timeout_s and end as 'error' rows."""
    import os

    n = len(os.sched_getaffinity(0)) * 8
    f = _one_run_campaign(tmp_path, "c", 1)
    assert main(["campaign", str(f), "--workers", str(n), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert f"--workers {n} is more than the {n // 8} CPUs" in err, err[:500]


@pytest.mark.parametrize("scenario", [123, 1.5, ["lateral_bending"]])
def test_hil_run_scenario_of_the_wrong_type_is_a_usage_error(tmp_path: Path, scenario: object) -> None:
    from rig.hil import Hil, HilUsageError

    with pytest.raises(HilUsageError, match=r"hil\.run\(scenario=.*\): expected a scenario name, a path"):
        Hil(tmp_path, firmware="inproc").run(scenario, duration=0.1)  # type: ignore[arg-type]


def test_resume_refuses_runs_whose_scenario_changed(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """A run's id hashes its axis values only: after an edit of [set] (or of the base scenario) the
    old rows kept their ids, and --resume counted 0.2 s results as runs of the 0.3 s campaign."""
    out = tmp_path / "out"
    f = _one_run_campaign(tmp_path, "c", 1)
    assert main(["campaign", str(f), "--workers", "1", "--out", str(out)]) == 0
    capsys.readouterr()
    f.write_text(f.read_text().replace("scenario.duration = 0.2", "scenario.duration = 0.3"))
    code = main(["campaign", str(f), "--workers", "1", "--out", str(out), "--resume"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1, err[:500]
    assert re.search(r"run \w{12} ran with another scenario \(scenario\.duration: 0\.2 then, "
                     r"0\.3 now\)", err), err[:500]
    # unchanged, --resume goes on: nothing to run again
    f.write_text(f.read_text().replace("scenario.duration = 0.3", "scenario.duration = 0.2"))
    assert main(["campaign", str(f), "--workers", "1", "--out", str(out), "--resume"]) == 0
    assert "0 runs to do (1 already in the table)" in capsys.readouterr().err


# -- seeded mutations: every value of a file replaced by hostile tokens -------------------------------

TOKENS = ["nan", "inf", "-inf", "-1", "0", "1e308", "-1e308", "1e-320", '""', '"x"', "true", "[]", "[1]",
          "{}", '"\\u202e"', '"' + "a" * 5000 + '"', "1979-05-27", "07:32:00", "[[1]]", '"1e"', '"|q1"',
          '"fault 9"',
          '"q1 > ."', '"5ms-"', '"pot1:open@"', '"link:delay=1e3"', "2147483648", "4294967295", "-0.0",
          '"../x"', "100001", '["rig", "none"]', "[nan]", "{uniform = [0, inf], count = 2}"]
_VALUE = re.compile(r"(=\s*)([^\n#]+)")


def _mutations(text: str, n: int, seed: int) -> list[str]:
    import random

    rng = random.Random(seed)
    spots = [m.span(2) for m in _VALUE.finditer(text)]
    out = []
    for _ in range(n):
        t = text
        for lo, hi in sorted(rng.sample(spots, rng.randint(1, 3)), reverse=True):
            t = t[:lo] + rng.choice(TOKENS) + t[hi:]
        out.append(t)
    return out


def test_mutated_scenarios_are_refused_in_one_line_or_load(tmp_path: Path) -> None:
    from rig.errors import RigError
    from rig.scenario import load_scenario
    from virtual_device import ProfileError

    base = (ROOT / "scenarios" / "open_pot_under_therapy.toml").read_text() + (
        '\n[[fixtures]]\ntype = "patient_force"\nprofile = "tremor"\namplitude = 1.0\nfrequency = 5.0\n'
        'direction = [0, 1, 0]\n\n[[criteria]]\nname = "x"\nrms = "|e1|"\nwindow = "1s-2s"\nabove = 0.0\n')
    f = tmp_path / "m.toml"
    for text in _mutations(base, 400, seed=1):
        f.write_text(text)
        why = ""
        try:
            load_scenario(f)
        except (RigError, ProfileError) as err:
            why = str(err)
        assert "\n" not in why and len(why) < 1500, why[:300]


def test_mutated_campaigns_are_refused_in_one_line_or_expand(tmp_path: Path) -> None:
    from rig.campaign import load_campaign
    from rig.campaign.spec import write_run_scenario
    from rig.errors import RigError

    doc = (ROOT / "docs" / "campaigns.md").read_text()
    base = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    f = tmp_path / "m.toml"
    for i, text in enumerate(_mutations(base, 150, seed=4)):
        f.write_text(text)
        why = ""
        try:
            camp = load_campaign(f)
            for r in camp.runs[:: max(1, len(camp.runs) // 2)]:
                write_run_scenario(camp, r, tmp_path / str(i) / r.id)
        except RigError as err:
            why = str(err)
        assert "\n" not in why and len(why) < 1500, why[:300]
