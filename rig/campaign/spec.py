"""Campaign files: a base scenario and its axes, expanded into runs with stable ids.

A campaign file (TOML, docs/campaigns.md) names a base scenario, fixed
overrides of its fields and the axes to sweep. Every run is the base
scenario's TOML with the run's values written into it, validated by the
scenario loader like any scenario file and saved in the run's folder, so
that ``rig run RUNS/<id>/scenario.toml`` repeats a run alone.

A run's id is a hash of its parameters (the axes' values), so the same
parameters keep their id when axes are added to or removed from around them,
and ``--resume`` recognises a run already done.
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.campaign.execute import SR_OF_FAULT
from rig.conditions import quoted
from rig.errors import RigError, ScenarioError
from rig.faults import FaultError, parse_fault
from rig.safety import REQUIREMENTS
from rig.scenario import (
    SCENARIO_DIR,
    SECTIONS,
    check_name,
    key_text,
    load_scenario,
    printable_line,
    read_text,
    resolve_profile,
    show,
)

#: the requirements a campaign can expect a fault to trip, by name: the orthosis's, and any other
#: a fault bit reports on some device (SR-8, the dead-man: rig/campaign/execute.py SR_OF_FAULT)
SR_NAMES = tuple(dict.fromkeys([r.sr for r in REQUIREMENTS] + sorted(
    sr for sr in SR_OF_FAULT.values() if sr.startswith("SR-"))))
CAMPAIGN_KEYS = ("name", "description", "scenario", "seeds", "seed", "timeout_s", "unset")
AXIS_KEYS = ("name", "field", "values", "uniform", "choice", "count", "faults", "onsets", "after",
             "patients")
FAULT_KEYS = ("spec", "length", "expect", "within_ms", "note")
#: a campaign expands to at most this many runs (the product of its axes' sizes, checked before
#: expanding: 6 axes of 40 values took 11 GB before the first run); a random axis draws at most this
MAX_RUNS = 100_000


class CampaignError(RigError):
    """A campaign file that cannot be expanded; the message names the file and the field."""


@dataclass(frozen=True)
class Expectation:
    """What a fault should trip: one of these requirements (or none), within a deadline."""

    srs: tuple[str, ...]  # () = no requirement is expected to catch it
    within_ms: float | None
    note: str = ""

    def text(self) -> str:
        return " or ".join(self.srs) if self.srs else "none"


@dataclass
class RunSpec:
    id: str
    #: the axes' values, by axis name (JSON types only)
    params: dict[str, Any]
    #: the scenario's TOML data (the base with this run's values)
    data: dict[str, Any]
    expect: Expectation | None = None


@dataclass
class Campaign:
    path: Path
    name: str
    description: str
    base: Path
    axes: list[str]
    runs: list[RunSpec]
    timeout_s: float | None
    meta: dict[str, Any] = field(default_factory=dict)

    def sample(self, n: int, seed: int) -> list[RunSpec]:
        """A seeded sample of ``n`` runs, in expansion order."""
        if n <= 0:
            raise CampaignError(f"--sample must be > 0, got {n}")
        if n >= len(self.runs):
            return list(self.runs)
        idx = np.random.default_rng(seed).choice(len(self.runs), size=n, replace=False)
        return [self.runs[i] for i in sorted(int(i) for i in idx)]


def run_id(params: dict[str, Any]) -> str:
    """The run's stable id: a hash of its parameters (order of keys aside)."""
    text = json.dumps(params, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _finite_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check_finite(path: Path, where: str, v: Any) -> None:
    """No NaN or infinity anywhere in a value, and nothing a scenario has no field for (a TOML
    date or time): what cannot be written into the run's scenario."""
    if isinstance(v, float) and not math.isfinite(v):
        raise _fail(path, where, f"expected a finite number, got {v}")
    if not isinstance(v, int | float | str | bool | list | dict):
        raise _fail(path, where, f"expected a number, a string, a boolean, a list or a table, got {show(v)}")
    if isinstance(v, list):
        for i, x in enumerate(v):
            _check_finite(path, f"{where}[{i}]", x)
    elif isinstance(v, dict):
        for k, x in v.items():
            _check_finite(path, f"{where}.{k}", x)


def _fail(path: Path, where: str, msg: str) -> CampaignError:
    return CampaignError(f"{path}: {where}: {msg}")


def _check_keys(path: Path, where: str, table: Any, known: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise _fail(path, where, f"expected a table, got {show(table)}")
    for k in table:
        if k not in known:
            raise _fail(path, f"{where}.{key_text(k)}", f"unknown key; known keys here: {', '.join(known)}")
    return table


def _resolve_base(path: Path, name: Any) -> Path:
    if not isinstance(name, str):
        raise _fail(path, "campaign.scenario", f"expected a scenario file or name, got {show(name)}")
    for cand in (path.parent / name, Path(name), SCENARIO_DIR / f"{name}.toml", SCENARIO_DIR / name):
        try:
            if cand.is_file():
                return cand
        except OSError:  # a name too long for the file system is no file of it
            continue
    raise _fail(path, "campaign.scenario", f"no such scenario {quoted(name)} (a path relative to the "
                "campaign file, or a name from `rig list`)")


def _dotted(field_: str) -> list[str]:
    """``seed`` / ``duration`` are short for ``scenario.seed`` / ``scenario.duration``; a section's
    name alone (``criteria``, ``fixtures``, ``faults``, ...) is that whole section."""
    parts = field_.split(".")
    if len(parts) == 1:
        return [parts[0]] if parts[0] in SECTIONS else ["scenario", parts[0]]
    return parts


def set_field(data: dict[str, Any], field_: str, value: Any) -> None:
    parts = _dotted(field_)
    if parts[0] not in SECTIONS:
        raise KeyError(f"{parts[0]}: unknown section; known: {', '.join(SECTIONS)}")
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise KeyError(f"{p} is not a table")
        node = nxt
    node[parts[-1]] = value


def unset_field(data: dict[str, Any], field_: str) -> bool:
    """Remove the field; False when the data has no such field (a typo would leave it in place)."""
    parts = _dotted(field_)
    node: Any = data
    for p in parts[:-1]:
        node = node.get(p, {}) if isinstance(node, dict) else {}
    if isinstance(node, dict) and parts[-1] in node:
        del node[parts[-1]]
        return True
    return False


@dataclass
class _Axis:
    name: str
    #: one entry per value of the axis: (params to record, how it changes the scenario data)
    values: list[tuple[dict[str, Any], Any]]


def _fault_axis(path: Path, where: str, ax: dict[str, Any], seed: int, n_joints: int | None = None) -> _Axis:
    faults = ax.get("faults")
    if not isinstance(faults, list) or not faults:
        raise _fail(path, f"{where}.faults", "expected a non-empty list of fault specs or tables "
                    "{spec = 'pot1:open', expect = 'SR-1'}")
    onsets = ax.get("onsets", [None])
    if isinstance(onsets, dict):  # a random sample of onsets: {uniform = [lo, hi], count = N}
        _check_keys(path, f"{where}.onsets", onsets, ("uniform", "count"))
        if "uniform" not in onsets:
            raise _fail(path, f"{where}.onsets",
                        "a random sample of onsets is {uniform = [lo, hi], count = N}")
        onsets = _random_values(path, f"{where}.onsets", onsets, seed, f"{ax.get('name', 'fault')}.onsets")
    if not isinstance(onsets, list) or not onsets or not all(
            o is None or (_finite_number(o) and o >= 0) for o in onsets):
        raise _fail(path, f"{where}.onsets",
                    f"expected a non-empty list of onset times (s, >= 0, finite), got {show(onsets)}")
    after = ax.get("after")
    if after is not None and (not _finite_number(after) or after <= 0):
        raise _fail(path, f"{where}.after", f"expected seconds of run after the onset (> 0, finite), "
                    f"got {show(after)}")
    values: list[tuple[dict[str, Any], Any]] = []
    seen: dict[tuple[str, Any], int] = {}
    for i, f in enumerate(faults):
        fw = f"{where}.faults[{i}]"
        entry = {"spec": f} if isinstance(f, str) else _check_keys(path, fw, f, FAULT_KEYS)
        spec = entry.get("spec")
        if not isinstance(spec, str) or not spec:
            raise _fail(path, f"{fw}.spec", f"expected a fault spec TARGET:KIND[=VALUE], got {show(spec)}")
        if "@" in spec:
            raise _fail(path, f"{fw}.spec", f"{show(spec)}: leave the schedule out, the axis' onsets give it "
                        "(and `length` its end)")
        length = entry.get("length")
        if length is not None and (not _finite_number(length) or float(length) <= 0):
            raise _fail(path, f"{fw}.length",
                        f"expected the fault's length in s (> 0, finite), got {show(length)}")
        # the same fault twice has one id (its parameters): the second would never run
        if (spec, length) in seen:
            raise _fail(path, fw, f"{show(spec)} is already faults[{seen[spec, length]}]; "
                        "give each fault once")
        seen[spec, length] = i
        expect = None
        if "expect" in entry:
            e = entry["expect"]
            srs = [e] if isinstance(e, str) else e
            if not isinstance(srs, list) or not srs or not all(isinstance(s, str) for s in srs):
                raise _fail(path, f"{fw}.expect",
                            f"expected an SR name, a non-empty list of them, 'none' or 'rig'; got {show(e)}")
            if len(srs) > 1 and ("rig" in srs or "none" in srs):
                raise _fail(path, f"{fw}.expect", f"{show(e)}: 'rig' stands alone, and so does 'none'; "
                            "a list names requirements (any of them catches the fault)")
            srs = [] if srs == ["none"] else srs
            for s in srs:
                if s not in SR_NAMES and srs != ["rig"]:
                    raise _fail(path, f"{fw}.expect", f"{show(s)}: unknown requirement; known: "
                                f"{', '.join(SR_NAMES)}, 'none' or 'rig'")
            within = entry.get("within_ms")
            if within is not None and (not _finite_number(within) or float(within) <= 0):
                raise _fail(path, f"{fw}.within_ms",
                            f"expected a deadline in ms (> 0, finite), got {show(within)}")
            note = entry.get("note", "")
            expect = Expectation(tuple(srs), float(within) if within is not None else None, str(note))
        for onset in onsets:
            if onset is None:
                full = spec
            elif length is None:
                full = f"{spec}@{float(onset)!r}s"
            else:
                full = f"{spec}@{float(onset)!r}s-{float(onset) + float(length)!r}s"
            try:
                parse_fault(full, n_joints=n_joints)  # the base scenario's device's targets
            except FaultError as err:
                raise _fail(path, f"{fw}.spec", str(err)) from None
            params = {"fault": spec if length is None else f"{spec}/{length:g}s",
                      "onset": None if onset is None else float(onset)}
            values.append((params, (full, None if onset is None or after is None
                                    else float(onset) + float(after), expect)))
    return _Axis(str(ax.get("name", "fault")), values)


def _random_values(path: Path, where: str, ax: dict[str, Any], seed: int, name: str) -> list[Any]:
    count = ax.get("count")
    if not isinstance(count, int) or isinstance(count, bool) or not 1 <= count <= MAX_RUNS:
        raise _fail(path, f"{where}.count",
                    f"a random axis needs count = N (1 to {MAX_RUNS}), got {show(count)}")
    # one stream per axis, from the campaign's seed and the axis' name: adding an axis keeps the others'
    rng = np.random.default_rng([seed, int(hashlib.sha256(name.encode()).hexdigest()[:8], 16)])
    if "uniform" in ax:
        lo_hi = ax["uniform"]
        if (not isinstance(lo_hi, list) or len(lo_hi) != 2 or not all(_finite_number(x) for x in lo_hi)
                or not lo_hi[0] < lo_hi[1] or not math.isfinite(float(lo_hi[1]) - float(lo_hi[0]))):
            raise _fail(path, f"{where}.uniform", f"expected [low, high] with low < high, both finite "
                        f"and high - low finite, got {show(lo_hi)}")
        # rounded so that the value written into the scenario is the value in the table
        return [round(float(x), 9) for x in rng.uniform(lo_hi[0], lo_hi[1], count)]
    choice = ax["choice"]
    if not isinstance(choice, list) or not choice:
        raise _fail(path, f"{where}.choice", f"expected a non-empty list, got {show(choice)}")
    _check_finite(path, f"{where}.choice", choice)
    return [choice[int(i)] for i in rng.integers(0, len(choice), count)]


def _axis(path: Path, i: int, ax: Any, seed: int, n_joints: int | None = None) -> _Axis:
    where = f"axis[{i}]"
    ax = _check_keys(path, where, ax, AXIS_KEYS)
    kinds_given = [k for k in ("field", "faults", "patients") if k in ax]
    if len(kinds_given) > 1:  # the others were ignored
        raise _fail(path, where, f"give one of field, faults, patients; got {', '.join(kinds_given)}")
    if "faults" in ax:
        return _fault_axis(path, where, ax, seed, n_joints)
    if "patients" in ax:
        pts = ax["patients"]
        if not isinstance(pts, list) or not pts:
            raise _fail(path, f"{where}.patients", "expected a list of fixture tables or 'none'")
        vals: list[tuple[dict[str, Any], Any]] = []
        labels: dict[str, int] = {}
        for j, p in enumerate(pts):
            label = "none" if p == "none" else str(p.get("name", f"{p['type']}#{j}")) \
                if isinstance(p, dict) and "type" in p else None
            if label is not None and label in labels:  # one label, one id: the second would never run
                raise _fail(path, f"{where}.patients[{j}]", f"the name {show(label)} is taken by "
                            f"patients[{labels[label]}]; give each patient its own name")
            if label is not None:
                labels[label] = j
            if p == "none":
                vals.append(({"patient": "none"}, None))
            elif isinstance(p, dict) and "type" in p:
                _check_finite(path, f"{where}.patients[{j}]", p)
                fx = {k: v for k, v in p.items() if k != "name"}
                vals.append(({"patient": label}, fx))
            else:
                raise _fail(path, f"{where}.patients[{j}]", f"expected 'none' or a fixture table with "
                            f"type = 'patient_push' | 'patient_force' and a name, got {show(p)}")
        return _Axis(str(ax.get("name", "patient")), [(v, ("patient", fx)) for v, fx in vals])
    fld = ax.get("field")
    if not isinstance(fld, str) or not fld:
        raise _fail(path, f"{where}.field", "expected a scenario field, e.g. 'controller.params.KP1' "
                    "(or faults = [...], patients = [...])")
    name = str(ax.get("name", fld.split(".")[-1]))
    kinds = [k for k in ("values", "uniform", "choice") if k in ax]
    if len(kinds) != 1:
        raise _fail(path, where, "give exactly one of values = [...] (a grid), uniform = [low, high] or "
                    "choice = [...] (a random sample, with count = N)")
    if kinds[0] == "values":
        v = ax["values"]
        if not isinstance(v, list) or not v:
            raise _fail(path, f"{where}.values", f"expected a non-empty list, got {show(v)}")
        if "count" in ax:
            raise _fail(path, f"{where}.count", "count goes with uniform or choice, not with values")
        _check_finite(path, f"{where}.values", v)
        values = v
    else:
        values = _random_values(path, where, ax, seed, name)
    # the value as the scenario has it: 1 and 1.0 are different parameters (and ids) on purpose
    return _Axis(name, [({name: x}, ("field", fld, x)) for x in values])


def load_campaign(path: str | Path) -> Campaign:
    """Parse a campaign file and expand it; every run's scenario is validated."""
    p = Path(path)
    if not p.is_file():
        raise CampaignError(f"{path}: no such campaign file")
    try:
        data = tomllib.loads(read_text(p, "campaign", CampaignError))
    except tomllib.TOMLDecodeError as err:
        raise CampaignError(f"{p}: TOML syntax error: {err}") from None
    except RecursionError:
        raise CampaignError(f"{p}: nested too deeply for TOML to read") from None
    for k in data:
        if k not in ("campaign", "set", "axis"):
            raise _fail(p, k, "unknown section; known: campaign, set, axis")
    c = _check_keys(p, "campaign", data.get("campaign", {}), CAMPAIGN_KEYS)
    if "scenario" not in c:
        raise _fail(p, "campaign.scenario", "missing; name the base scenario (a file or a name from "
                    "`rig list`)")
    base = _resolve_base(p, c["scenario"])
    name = c.get("name", p.stem)
    if not isinstance(name, str):
        raise _fail(p, "campaign.name", f"expected a name, got {show(name)}")
    check_name(p, "campaign.name", name)  # it names the default output folder, runs/campaigns/<name>
    description = c.get("description", "")
    if not isinstance(description, str) or not printable_line(description):
        raise _fail(p, "campaign.description", f"expected one line of text, got {show(description)}")
    seed = c.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise _fail(p, "campaign.seed", f"expected an integer >= 0 (seeds the random axes), got {show(seed)}")
    timeout = c.get("timeout_s")
    if timeout is not None and (not _finite_number(timeout) or timeout <= 0):
        raise _fail(p, "campaign.timeout_s",
                    f"expected a wall-clock limit per run in s (> 0, finite), got {show(timeout)}")
    try:
        base_data = tomllib.loads(read_text(base, "scenario", CampaignError))
    except CampaignError as err:
        raise _fail(p, "campaign.scenario", str(err)) from None
    except tomllib.TOMLDecodeError as err:
        raise _fail(p, "campaign.scenario", f"{base}: TOML syntax error: {err}") from None
    unset = c.get("unset", [])
    if not isinstance(unset, list) or not all(isinstance(u, str) for u in unset):
        raise _fail(p, "campaign.unset", f"expected a list of scenario fields, got {show(unset)}")
    for i, u in enumerate(unset):
        if not unset_field(base_data, u):
            raise _fail(p, f"campaign.unset[{i}]", f"{show(u)} is not a field of the base scenario "
                        f"{base.name}; "
                        "nothing to remove (a typo would leave the field in place)")
    fixed = data.get("set", {})
    if not isinstance(fixed, dict):
        raise _fail(p, "set", "expected a table of scenario fields, e.g. \"scenario.duration\" = 4.0")
    _check_finite(p, "set", fixed)
    for k, v in _flatten(fixed):
        try:
            set_field(base_data, k, v)
        except KeyError as err:
            raise _fail(p, f"set.{k}", str(err.args[0])) from None
    raw_axes = data.get("axis", [])
    if not isinstance(raw_axes, list):
        raise _fail(p, "axis", "expected an array of tables [[axis]]")
    n_joints = _base_joints(base, base_data)
    axes = [_axis(p, i, a, seed, n_joints) for i, a in enumerate(raw_axes)]
    if "seeds" in c:
        s = c["seeds"]
        if (not isinstance(s, list) or not s
                or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in s)):
            raise _fail(p, "campaign.seeds", f"expected a list of integer seeds, got {show(s)}")
        axes.append(_Axis("seed", [({"seed": x}, ("field", "scenario.seed", x)) for x in s]))
    names = [a.name for a in axes]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise _fail(p, "axis", f"two axes named {show(sorted(dup)[0])}; give one a different name")
    total = math.prod(len(a.values) for a in axes)
    if total > MAX_RUNS:  # checked before expanding: the expansion itself would exhaust the memory
        sizes = " x ".join(f"{a.name} {len(a.values)}" for a in axes)
        raise _fail(p, "axis", f"expands to {total} runs ({sizes}); at most {MAX_RUNS}: fewer values or "
                    "counts, or split the campaign")
    runs: list[RunSpec] = []
    seen: dict[str, dict[str, Any]] = {}
    for combo in itertools.product(*(a.values for a in axes)) if axes else [()]:
        params: dict[str, Any] = {}
        d = copy.deepcopy(base_data)
        expect: Expectation | None = None
        for pv, change in combo:
            params.update(pv)
            expect = _apply(p, d, change) or expect
        rid = run_id(params)
        if rid in seen:
            continue  # the same parameters twice (e.g. a repeated value): one run
        seen[rid] = params
        runs.append(RunSpec(rid, params, d, expect))
    return Campaign(path=p, name=name, description=description,
                    base=base, axes=[n for a in axes for n in _axis_columns(a)], runs=runs,
                    timeout_s=float(timeout) if timeout is not None else None)


def _base_joints(base: Path, base_data: dict[str, Any]) -> int | None:
    """The joint count of the base scenario's device (with ``[set]`` applied), which names the fault
    targets (pot7 on the exoskeleton); None when the profile does not resolve (each run's scenario
    is validated, and says why)."""
    from virtual_device.profile import DEFAULT_PROFILE

    name = base_data.get("scenario", {}).get("profile", DEFAULT_PROFILE)
    try:
        return len(resolve_profile(base, name).joints) if isinstance(name, str) else None
    except ScenarioError:
        return None


def _axis_columns(a: _Axis) -> list[str]:
    return list(a.values[0][0]) if a.values else [a.name]


def _flatten(t: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """``[set]`` as dotted fields: ``scenario.duration = 4`` and ``"scenario.duration" = 4`` alike."""
    out: list[tuple[str, Any]] = []
    for k, v in t.items():
        if isinstance(v, dict):
            out += _flatten(v, f"{prefix}{k}.")
        else:
            out.append((f"{prefix}{k}", v))
    return out


def _apply(path: Path, d: dict[str, Any], change: Any) -> Expectation | None:
    if change is None:
        return None
    if change[0] == "field":
        try:
            set_field(d, change[1], change[2])
        except KeyError as err:
            raise _fail(path, f"axis field {change[1]}", str(err.args[0])) from None
        return None
    if change[0] == "patient":
        if change[1] is not None:
            d.setdefault("fixtures", []).append(dict(change[1]))
        return None
    spec, duration, expect = change
    d.setdefault("faults", []).append({"spec": spec})
    if duration is not None:
        d.setdefault("scenario", {})["duration"] = duration
    return expect  # type: ignore[no-any-return]


# -- writing the run's scenario -------------------------------------------------------------------

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise ValueError(f"{show(v)} cannot be written to a scenario")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # TOML basic strings take JSON's escapes
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise ValueError(f"{show(v)}: not a TOML value")


def _key(k: str) -> str:
    return k if k.replace("_", "").replace("-", "").isalnum() else json.dumps(k)


def to_toml(data: dict[str, Any], header: str = "") -> str:
    """TOML text of a scenario's data (tables, arrays of tables, plain values)."""
    lines = [f"# {h}" for h in header.splitlines()] if header else []
    for sec, body in data.items():
        if isinstance(body, list) and all(isinstance(x, dict) for x in body):
            for item in body:
                lines += ["", f"[[{_key(sec)}]]"]
                lines += [f"{_key(k)} = {_toml_value(v)}" for k, v in item.items()]
        elif isinstance(body, dict):
            lines += ["", f"[{_key(sec)}]"]
            plain = {k: v for k, v in body.items() if not isinstance(v, dict)}
            lines += [f"{_key(k)} = {_toml_value(v)}" for k, v in plain.items()]
            for k, v in body.items():
                if isinstance(v, dict):
                    lines += ["", f"[{_key(sec)}.{_key(k)}]"]
                    lines += [f"{_key(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
        else:
            lines.append(f"{_key(sec)} = {_toml_value(body)}")
    return "\n".join(lines).lstrip("\n") + "\n"


def write_run_scenario(camp: Campaign, run: RunSpec, run_dir: Path) -> Path:
    """Write and validate the run's scenario file; a user's error names the run and the field."""
    run_dir.mkdir(parents=True, exist_ok=True)
    d = copy.deepcopy(run.data)
    d.setdefault("scenario", {})["name"] = f"{camp.name}_{run.id}"
    header = (f"campaign {camp.path} run {run.id}\nparameters: {json.dumps(run.params, sort_keys=True)}\n"
              f"base: {camp.base}")
    path = run_dir / "scenario.toml"
    tmp = path.with_suffix(".toml.tmp")
    tmp.write_text(to_toml(d, header))
    tmp.replace(path)
    try:
        load_scenario(path)
    except ScenarioError as err:
        where = ", ".join(f"{key_text(str(k))}={v if len(str(v)) <= 60 else show(v)}"
                          for k, v in run.params.items())
        raise CampaignError(f"{camp.path}: run {run.id} ({where}): {err}") from None
    return path
