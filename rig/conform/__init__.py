"""``rig conform``: does a firmware keep docs/protocol.md and docs/safety.md?

The rig plays the device at the message level (no simulator): each
requirement of docs/conformance.md sends its frames, reads the answers and
becomes a row with what was sent, what came back, pass or fail and the
evidence. A host firmware (``--firmware PATH``) is started on a pty by the
launch contract of docs/protocol.md; a board is reached with
``--link serial://…``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from firmware_link import load_catalogue, open_link
from rig.conform.checks import CHECKS, Failed, Row
from rig.conform.session import Session
from rig.errors import RigError
from rig.handshake import bad_frames_seen
from rig.processes import FirmwareProcess, describe_exit, firmware_link_url, release_link, start_on_link

__all__ = ["CHECKS", "Row", "conform", "format_rows"]


def device_joints(profile: str | Path | None) -> int:
    """The joint count of the device ``rig conform --profile`` names (a profile name or file; None:
    the default profile's), one of the orthosis's hardware class; RigError (one line) for a
    device the suite does not cover."""
    from rig.scenario import profile_option
    from virtual_device import device_spec, load_profile
    from virtual_device.profile import DEFAULT_PROFILE

    if profile is None or (isinstance(profile, str) and not profile.endswith(".toml") and "/" not in profile):
        prof = load_profile(profile or DEFAULT_PROFILE)
    else:
        prof = profile_option(profile)
    spec = device_spec(prof)
    if spec.drives != ("pwm",) * spec.n_joints or spec.ft_sensor or spec.deadman:
        raise RigError(f"--profile {profile}: {prof.name} has torque drives (D/A torque references, no "
                       "current sensor or H-bridge) or an F/T sensor or dead-man button: rig conform's "
                       "rows are the pwm class's protocol (duties, current sensors, DIAG) and do not cover "
                       f"it; its safety requirements: rig verify-safety --device {Path(str(prof.path)).stem}")
    return spec.n_joints


def conform(firmware: str | Path | None = None, link: str = "pty", only: list[str] | None = None,
            stderr_path: Path | None = None, closed_loop: Path | None = None,
            profile: str | Path | None = None) -> dict[str, Any]:
    """Run every requirement (or ``only`` these ids); ``{"requirements": [...], "passed": bool}``.

    ``profile``: the device (a profile name or file; None: the default profile's), a device of the
    orthosis's hardware class with any joint count: its catalogue, and its firmware build when
    ``firmware`` is the rig's own. ``closed_loop``: also run ``rig verify-safety``'s closed-loop
    scenarios (rig/safety.py) against the simulated device, their logs in that directory, one more
    row per SR (the default profile only)."""
    from firmware_link.catalogue import catalogue_for_joints
    from rig.processes import DEFAULT_JOINTS
    from virtual_device.profile import DEFAULT_PROFILE

    known = [c[0] for c in CHECKS]
    n_joints = device_joints(profile)
    if closed_loop is not None and profile not in (None, DEFAULT_PROFILE):
        raise RigError(f"--closed-loop runs verify-safety's scenarios of {DEFAULT_PROFILE}; not with "
                       f"--profile {profile} (run rig conform without --closed-loop)")
    for name in only or []:
        if name not in known and not (closed_loop and name.removesuffix(" closed loop") in known):
            raise RigError(f"--only {name}: no such requirement; known: {', '.join(known)}")
    if link.startswith("can"):
        raise RigError(f"--link {link}: rig conform checks the serial framing (COBS, CRC, bad frames); "
                       "use a pty or serial:// link (CAN is not covered yet)")
    cat = load_catalogue() if n_joints == DEFAULT_JOINTS else catalogue_for_joints(n_joints)
    lk = open_link(firmware_link_url(firmware, link), cat)
    proc: FirmwareProcess | None = None
    rows: list[Row] = []
    t_start = time.perf_counter()
    try:
        # a pty, or --firmware qemu's datagram link; the rig's own builds for the device's joint count
        proc = start_on_link(lk, firmware, stderr_path, n_joints)
        if proc is None and firmware is not None:
            raise RigError("--firmware goes with a pty link; a board on --link serial://… runs its own")
        alive = proc.alive if proc else (lambda: True)
        s = Session(lk, cat, alive=alive)
        released = False
        for rid, title, fn in CHECKS:
            if only and rid not in only:
                continue
            if rows and rows[0].id == "handshake" and not rows[0].passed:
                rows.append(Row(rid, title, "-", "-", False, "not checked: the handshake failed"))
                continue
            if proc is not None and not proc.alive():
                gone = f"the firmware is gone ({describe_exit(proc.poll())}); last stderr: "
                rows.append(Row(rid, title, "-", "-", False, gone + " | ".join(proc.last_lines(3))))
                continue
            try:
                sent, got, evidence = fn(s)
                rows.append(Row(rid, title, sent, got, True, evidence))
            except Failed as err:
                why = str(err)
                if rid == "handshake":
                    seen = bad_frames_seen(lk)
                    if seen:
                        why += f"; {seen}"
                    if proc is not None and not proc.alive():
                        why += f"; the firmware exited ({describe_exit(proc.poll())})"
                rows.append(Row(rid, title, (fn.__doc__ or "").strip().split("\n")[0], why, False, why))
            if proc is not None and not released:
                release_link(lk)  # the firmware holds it by now: its exit shows as a closed link
                released = True
    finally:
        if proc is not None:
            proc.stop()
        lk.close()
    if closed_loop is not None:
        rows += closed_loop_rows(closed_loop, firmware, link, only)
    return {"requirements": [r.as_dict() for r in rows], "passed": bool(rows) and all(r.passed for r in rows),
            "firmware": str(firmware or "native"), "link": link, "joints": n_joints,
            "wall_seconds": round(time.perf_counter() - t_start, 3)}


def closed_loop_rows(out_dir: Path, firmware: str | Path | None, link: str,
                     only: list[str] | None) -> list[Row]:
    """One row per safety requirement from rig/safety.py's closed-loop runs."""
    from rig.safety import verify

    rows = []
    srs = {x.removesuffix(" closed loop") for x in only or [] if x.startswith("SR-")}
    one = next(iter(srs)) if len(srs) == 1 and only and len(only) == 1 else None
    for r in verify(out_dir, firmware=str(firmware) if firmware is not None else None, only=one,
                    progress=False, link=link):
        rid = f"{r['sr']} closed loop"
        if only and r["sr"] not in only and rid not in only:
            continue
        ms = r.get("reaction_ms")
        got = r.get("error") or ("no reaction" if ms is None else f"reaction {ms:.0f} ms")
        evidence = (f"{got}, deadline {r['deadline_ms']:g} ms (rig verify-safety; logs in "
                    f"{out_dir / r['sr']})")
        rows.append(Row(rid, f"{r['title']}, closed loop", str(r.get("fault")), got, bool(r["passed"]),
                        evidence))
    return rows


def format_rows(report: dict[str, Any]) -> str:
    lines = []
    for r in report["requirements"]:
        mark = "pass" if r["passed"] else "FAIL"
        lines.append(f"{mark}  {r['id']:<18} {r['title']}")
        if r["passed"]:
            lines.append(f"      {r['evidence']}")
        else:
            lines.append(f"      sent: {r['sent']}")
            lines.append(f"      got:  {r['received']}")
            lines.append(f"      why:  {r['evidence']}")
    n_bad = sum(not r["passed"] for r in report["requirements"])
    lines.append(f"{len(report['requirements']) - n_bad} of {len(report['requirements'])} requirements met"
                 + ("" if not n_bad else f"; {n_bad} failed") + f" ({report['wall_seconds']:.1f} s)")
    return "\n".join(lines)
