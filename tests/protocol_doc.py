"""docs/protocol.md's PARAM table, read by the tests and by tests/fakefw.py.

The table is the contract a third-party firmware implements; reading it
here (instead of a copy) keeps the docs, the test firmware and the checks
of the project's firmware on one source.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"
RANGES = ("any", "≠ 0", "> 0", "≥ 0", "(0, 1]", "flag")
#: the closed ranges of the torque class's table ("Torque drives, the F/T sensor and the dead-man")
_CLOSED = re.compile(r"\[(-?[\d.]+), (-?[\d.]+)\]")


@dataclass(frozen=True)
class Param:
    id: int
    name: str
    unit: str
    range: str
    default: float
    meaning: str


def param_table(doc: Path = DOC, heading: str = "### Parameters (`PARAM.param_id`)") -> dict[str, Param]:
    text = doc.read_text()
    start = text.index(heading)
    out: dict[str, Param] = {}
    for line in text[start:].splitlines():
        cells = [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line.strip()[1:-1])]
        if len(cells) != 6 or not cells[0].isdigit():
            if out and line.startswith("## "):
                break
            continue
        pid, name, unit, rng, default, meaning = cells
        if rng not in RANGES and not _CLOSED.fullmatch(rng):
            raise ValueError(f"docs/protocol.md: PARAM {name}: range {rng!r} is not one of {RANGES}")
        out[name] = Param(int(pid), name, unit, rng, float(default), meaning)
    return out


def extra_param_table(doc: Path = DOC) -> dict[str, Param]:
    """The PARAM table of the torque class and the device extras (joints 1 and 2 of TQj_*)."""
    return param_table(doc, "## Torque drives, the F/T sensor and the dead-man")


def accepts(rng: str, v: float) -> bool:
    """Whether a value is inside a documented range."""
    if not math.isfinite(v):
        return False
    closed = _CLOSED.fullmatch(rng)
    if closed:
        return float(closed.group(1)) <= v <= float(closed.group(2))
    return {"any": True, "flag": True, "≠ 0": v != 0.0, "> 0": v > 0.0, "≥ 0": v >= 0.0,
            "(0, 1]": 0.0 < v <= 1.0}[rng]


def probes(rng: str) -> list[float]:
    """Values at and around a range's edges."""
    common = [math.nan, math.inf, -math.inf]
    closed = _CLOSED.fullmatch(rng)
    if closed:
        lo, hi = float(closed.group(1)), float(closed.group(2))
        return [*common, lo - 0.5, lo, hi, hi + 0.5]
    return common + {"any": [-1e3, 0.0, 1e3], "flag": [0.0, 1.0], "≠ 0": [0.0, -0.5, 0.5],
                     "> 0": [0.0, -1e-3, 1e-3, 1e3], "≥ 0": [0.0, -1e-3, 1e3],
                     "(0, 1]": [0.0, 1e-3, 1.0, 1.001, -0.5]}[rng]
