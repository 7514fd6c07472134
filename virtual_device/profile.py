"""Device profiles: one TOML file with every parameter, its unit and its source.

Each entry is ``name = { value = …, unit = "…", source = "…" }``. Errors name
the file, the dotted field path and what was expected.

Joints: ``device.joints`` names them, j = 1..N in that order; the per-joint numbers are
``geometry.q{j}_limits`` (end stops) and ``firmware.q{j}_soft_limits`` (:func:`check_joints`).
A shared section ([motor], [potentiometer], [current_sensor], [hbridge]) serves every joint;
a sub-table ``[motor.JOINT]`` overrides some of its entries for the joint named JOINT
(:meth:`Profile.for_joint`). ``device.urdf`` may name a URDF file (relative to the profile)
whose revolute joints, in order, are the device's joints (sim/urdf.py checks it).
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

PROFILE_DIR = Path(__file__).with_name("profiles")
DEFAULT_PROFILE = "cervical_orthosis"
#: shared sections a joint may override with a sub-table [SECTION.JOINT]
JOINT_SECTIONS = ("motor", "hbridge", "potentiometer", "current_sensor")


class ProfileError(ValueError):
    """A device profile that cannot be used; the message names file and field."""


@dataclass(frozen=True)
class Param:
    value: Any
    unit: str
    source: str


class Profile:
    """A loaded device profile. ``p["motor.resistance"]`` is the value."""

    def __init__(self, path: Path, data: dict[str, Any]) -> None:
        self.path = path
        self.data = data
        if not isinstance(data.get("device", {}), dict):
            raise ProfileError(f"{path}: device: expected a table [device] (name, joints)")
        self.name = str(data.get("device", {}).get("name", path.stem))
        self.params: dict[str, Param] = {}
        #: the joint whose overrides this view reads (:meth:`for_joint`); None: the shared values
        self.joint: str | None = None
        names = data.get("device", {}).get("joints")
        names = [str(x) for x in names] if isinstance(names, list) else []
        for section, body in data.items():
            if section == "device":
                continue
            if not isinstance(body, dict):
                raise ProfileError(f"{path}: [{section}] must be a table of parameters")
            for key, entry in body.items():
                where = f"{section}.{key}"
                if (section in JOINT_SECTIONS and key in names and isinstance(entry, dict)
                        and set(entry) != {"value", "unit", "source"}):
                    for sub, e in entry.items():  # [SECTION.JOINT]: per-joint overrides
                        self._add(f"{where}.{sub}", e, f" (an override of {section}.{sub} for joint {key})")
                    continue
                self._add(where, entry, "")

    def _add(self, where: str, entry: Any, what: str) -> None:
        path = self.path
        if not isinstance(entry, dict) or set(entry) != {"value", "unit", "source"}:
            section = where.split(".", 1)[0]
            hint = (f"; or a per-joint table [{section}.JOINT], JOINT one of device.joints"
                    if section in JOINT_SECTIONS and not what else "")
            raise ProfileError(
                f"{path}: {where}{what}: expected {{ value = …, unit = \"…\", source = \"…\" }}{hint}"
            )
        if not str(entry["source"]).strip():
            raise ProfileError(f"{path}: {where}: source is empty; cite it or mark it [E]/[D]")
        self.params[where] = Param(entry["value"], str(entry["unit"]), str(entry["source"]))

    def for_joint(self, j: int) -> Profile:
        """The profile as joint ``j`` (0-based) sees it: ``motor.ratio`` reads
        ``motor.JOINT.ratio`` where the profile overrides it for that joint's name."""
        view = copy.copy(self)
        view.joint = self.joints[j]
        return view

    def _key(self, key: str) -> str:
        if self.joint is not None:
            section, _, rest = key.partition(".")
            own = f"{section}.{self.joint}.{rest}"
            if own in self.params:
                return own
        return key

    def __getitem__(self, key: str) -> Any:
        try:
            return self.params[self._key(key)].value
        except KeyError:
            raise ProfileError(f"{self.path}: missing parameter {key}") from None

    def number(self, key: str, *, positive: bool = False, min_value: float | None = None) -> float:
        v = self[key]
        key = self._key(key)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ProfileError(f"{self.path}: {key}: expected a number in {self.params[key].unit}, got {v!r}")
        if positive and v <= 0:
            raise ProfileError(f"{self.path}: {key}: expected a positive number, got {v}")
        if min_value is not None and v < min_value:
            raise ProfileError(f"{self.path}: {key}: expected at least {min_value}, got {v}")
        return float(v)

    def vector(self, key: str, n: int) -> tuple[float, ...]:
        v = self[key]
        key = self._key(key)
        if not isinstance(v, list) or len(v) != n or not all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v):
            raise ProfileError(f"{self.path}: {key}: expected a list of {n} finite numbers, got {v!r}")
        return tuple(float(x) for x in v)

    @property
    def joints(self) -> list[str]:
        j = self.data.get("device", {}).get("joints")
        if not isinstance(j, list) or not j:
            raise ProfileError(f"{self.path}: device.joints: expected a list of joint names")
        return [str(x) for x in j]

    @property
    def n_joints(self) -> int:
        """N, the number of joints: ``len(device.joints)``."""
        return len(self.joints)

    @property
    def urdf(self) -> Path | None:
        """``device.urdf``: the URDF file the plant loads (relative to the profile's folder), or
        None when the plant generates its own (sim/urdf.py: the orthosis's gimbal)."""
        v = self.data.get("device", {}).get("urdf")
        if v is None:
            return None
        if not isinstance(v, str) or not v.strip():
            raise ProfileError(f"{self.path}: device.urdf: expected the name of a URDF file next to the "
                               f"profile, got {v!r}")
        return (self.path.parent / v).resolve()

    @property
    def status(self) -> str:
        """``device.status``: "loop" (default) when the rig's loop, firmware and catalogue run the
        device; "model" for a device described and simulated (sim/) that the loop does not run yet."""
        v = self.data.get("device", {}).get("status", "loop")
        if v not in ("loop", "model"):
            raise ProfileError(f"{self.path}: device.status: expected \"loop\" or \"model\", got {v!r}")
        return str(v)


def check_joints(prof: Profile) -> None:
    """The per-joint numbers against ``device.joints``: its names unique, and for j = 1..N
    ``geometry.q{j}_limits`` (and ``firmware.q{j}_soft_limits`` when the profile has any), none
    beyond N. One ProfileError naming the first field missing or left over."""
    names = prof.joints
    n = len(names)
    if len(set(names)) != n:
        dup = next(x for x in names if names.count(x) > 1)
        raise ProfileError(f"{prof.path}: device.joints: joint {dup!r} named twice; each joint needs a "
                           f"name of its own")
    joints = f"device.joints names {n} joint{'s' if n != 1 else ''} ({', '.join(names)})"
    for section, suffix, required in (("geometry", "limits", True), ("firmware", "soft_limits", False)):
        given = [k for k in prof.params if k.startswith(f"{section}.q") and k.endswith(f"_{suffix}")
                 and k[len(section) + 2:-len(suffix) - 1].isdigit()]
        if not given and not required:
            continue
        want = [f"{section}.q{j}_{suffix}" for j in range(1, n + 1)]
        for key in want:
            if key not in prof.params:
                span = f"q1_{suffix}" if n == 1 else f"q1_{suffix} .. q{n}_{suffix}"
                raise ProfileError(f"{prof.path}: {key}: missing; {joints}: give {section}.{span}, "
                                   f"[low, high] in deg")
        for key in sorted(set(given) - set(want)):
            raise ProfileError(f"{prof.path}: {key}: {joints}, there is no such joint; remove it or "
                               f"add the joint to device.joints")


def list_profiles() -> list[Profile]:
    """Every profile shipped in the profile folder, by file name."""
    return [load_profile(f) for f in sorted(PROFILE_DIR.glob("*.toml"))]


def profile_from_text(text: str, path: str | Path) -> Profile:
    """A profile from its TOML text (as a run's log records it); ``path`` names it in errors."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ProfileError(f"{path}: TOML syntax: {err}") from err
    return Profile(Path(path), data)


def load_profile(name_or_path: str | Path = DEFAULT_PROFILE) -> Profile:
    """Load a profile by name (``profiles/<name>.toml``) or by path."""
    p = Path(name_or_path)
    if not p.suffix:
        p = PROFILE_DIR / f"{p}.toml"
    if not p.is_file():
        known = ", ".join(sorted(f.stem for f in PROFILE_DIR.glob("*.toml")))
        raise ProfileError(f"device profile {name_or_path!s} not found (known: {known})")
    try:
        data = tomllib.loads(p.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ProfileError(f"{p}: not UTF-8 (byte {err.start}); save it as UTF-8") from None
    except tomllib.TOMLDecodeError as err:
        raise ProfileError(f"{p}: TOML syntax: {err}") from err
    return Profile(p, data)
