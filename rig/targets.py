"""Firmware targets besides the host binary: the Cortex-M4F build under QEMU.

``--firmware qemu`` builds ``firmware/build/qemu/orthosis-eth.elf`` (``make -C
firmware qemu``, hard-float Cortex-M4F) and runs it on QEMU's ``mps2-an386``
machine with the rig's link in datagrams on the board's LAN9118 Ethernet
controller (firmware_link/dgram_link.py): under emulation that moves a frame
per hand-off where a UART moves a byte, the difference between about 0.7x and
several times real time here (docs/qemu.md, "Speed"). ``--firmware qemu-uart``
runs ``orthosis.elf``, the same firmware with the link on UART0, the board's
own link. ``--firmware PATH.elf`` runs any ELF built for that machine, on the
link it was built for (a datagram ELF carries :data:`DGRAM_MARKER`).

Either way :func:`resolve_target` returns a *launcher*: a small shell script
that takes the host firmware's command line (``--device PATH [--quiet]``, or
``--dgram-fd N`` for the datagram link) and ``exec``\\ s qemu-system-arm with

* the link: UART0 on the rig's pty (``-serial PATH``), or the LAN9118 on the
  rig's UDP socket (``-netdev dgram,local.type=fd``, the socket QEMU inherits),
* UART1 on the launcher's stderr (``-serial file:/dev/stderr``): the
  console, so the firmware's event lines land in ``firmware.stderr.log``
  exactly like the host binary's,
* semihosting on, so that a fault handler can end the emulator with a
  failure status (the rig then sees the firmware exit, as for a crash),
* ``-icount shift=3,sleep=on``: one guest instruction is 8 ns of guest time
  (125 M instructions per guest second, the TM4C1294's 120 MHz at one
  instruction a cycle); the counters the port reads follow the instruction
  count while the CPU runs, which gives the per-step instruction counts.
  ``sleep=on`` lets guest time follow the host clock while the CPU idles in
  WFI, so the firmware's wall-clock watchdog measures real seconds.

Because the launcher ``exec``\\ s (through ``setpriv --pdeathsig TERM`` when
util-linux has it), the process the rig starts *is* QEMU: the rig's
SIGTERM/SIGKILL, SIGSTOP and its exit status reach the emulator directly,
and the kernel ends QEMU if the rig itself dies. Nothing else needs to
know the firmware is emulated: rig/processes.py calls :func:`resolve_target`
from ``resolve_firmware`` and :func:`link_for` from ``firmware_link_url`` (the
hooks), and every command that takes ``--firmware`` (run, bench,
verify-safety, reproduce, validate-estimator) accepts ``qemu`` and ``qemu-uart``.

Lockstep results do not depend on emulated time: the firmware's outputs are
a function of the bytes the rig sends (its time is the rig's tick), so the
same seeded run gives the same log twice (tests/test_qemu.py), on either link.
"""

from __future__ import annotations

import hashlib
import os
import re
import shlex
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from rig.errors import FirmwareError

PACKAGES = "gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"
QEMU = "qemu-system-arm"
ARM_CC = "arm-none-eabi-gcc"
MACHINE = "mps2-an386"
#: 2**3 ns of guest time per instruction (see the module docstring)
ICOUNT_SHIFT = 3
#: the counter the port's statistics count in (the MPS2 system clock)
COUNT_HZ = 25_000_000
#: the TM4C1294's budget, the board the ELF's linker script is cut to (TM4C1294NCPDT datasheet)
BOARD_NAME = "TM4C1294NCPDT"
BOARD_FLASH = 1024 * 1024
BOARD_RAM = 256 * 1024
BOARD_CLOCK_HZ = 120_000_000

INSTALL_HINT = f"install them with: apt-get install {PACKAGES}"


#: the names of the two builds: the link in datagrams on the LAN9118 (the default: fast under
#: emulation) and on UART0 (the board's link)
TARGETS = {"qemu": "orthosis-eth.elf", "qemu-uart": "orthosis.elf"}
#: what a datagram-link ELF contains (firmware/port/qemu/eth.c, link_description)
DGRAM_MARKER = b"orthosis-link=lan9118-dgram"


def is_target(spec: str | Path | None) -> bool:
    """``qemu``, ``qemu-uart`` or a path ending in ``.elf``: firmware this module runs."""
    return spec in TARGETS or (spec is not None and str(spec).endswith(".elf"))


def elf_link(elf: Path) -> str:
    """``dgram`` when ``elf`` was built with the LAN9118 link, else ``pty`` (UART0)."""
    try:
        return "dgram" if DGRAM_MARKER in elf.read_bytes() else "pty"
    except OSError:
        return "pty"  # resolve_target says what is wrong with the file


def link_for(spec: str | Path) -> str:
    """The link URL the rig opens for target ``spec``: ``dgram`` or ``pty``."""
    if spec in TARGETS:
        return "dgram" if spec == "qemu" else "pty"
    return elf_link(Path(spec))


def missing_tools(need_compiler: bool = True) -> list[str]:
    """The programs the QEMU target needs that are not on PATH."""
    tools = [QEMU] + ([ARM_CC] if need_compiler else [])
    return [t for t in tools if shutil.which(t) is None]


def missing_message(tools: list[str]) -> str:
    return f"--firmware qemu needs {' and '.join(tools)}, which are not installed; {INSTALL_HINT}"


def firmware_dir() -> Path:
    from rig.processes import FIRMWARE_DIR

    return FIRMWARE_DIR


def build_qemu_firmware(quiet: bool = True, name: str = "qemu-uart", device: object = None) -> Path:
    """``make -C firmware qemu`` (incremental; FirmwareBuildError names the missing
    packages); return the ELF of target ``name``. ``device``: a joint count or a
    firmware_link DeviceSpec (None: the default profile's), whose build it is
    (build/qemu-<tag>, rig/processes.py build_dir)."""
    from rig.processes import DEFAULT_JOINTS, build_firmware

    return build_firmware("qemu", quiet, DEFAULT_JOINTS if device is None else device).parent / TARGETS[name]


def qemu_command(elf: Path, device: str = "$dev", link: str = "pty") -> list[str]:
    """The emulator's command line for ``elf`` with its link on ``device``: UART0 on a tty
    path (``link="pty"``), or the LAN9118 on an inherited UDP socket, ``device`` its fd
    (``link="dgram"``)."""
    if link == "dgram":
        wire = ["-netdev", f"dgram,id=link,local.type=fd,local.str={device}",
                "-net", "nic,model=lan9118,netdev=link", "-serial", "null"]
    else:
        wire = ["-nic", "none", "-serial", device]
    return [QEMU, "-M", MACHINE, "-nodefaults", "-display", "none",
            "-icount", f"shift={ICOUNT_SHIFT},sleep=on",
            "-semihosting-config", "enable=on,target=native",
            "-kernel", str(elf), *wire, "-serial", "file:/dev/stderr"]


_LAUNCHER = """#!/bin/sh
# Written by rig/targets.py: {elf_name} on QEMU {machine}, its link {link_text}, with the
# host firmware's command line ({usage}); see docs/qemu.md.
dev=
while [ $# -gt 0 ]; do
  case "$1" in
    {option})
      [ $# -ge 2 ] || {{ echo "orthosis-qemu: {option} needs a value" >&2; exit 2; }}
      dev=$2; shift 2 ;;
    --quiet) shift ;;
    *) echo "orthosis-qemu: unsupported option $1: {elf_name} speaks the serial framing {link_text}" \\
         "({usage}); {hint_link}" >&2; exit 2 ;;
  esac
done
[ -n "$dev" ] || {{ echo "usage: $0 {usage}" >&2; exit 2; }}{check}
command -v {qemu} >/dev/null 2>&1 || {{ echo "orthosis-qemu: {qemu} not found; {hint}" >&2; exit 127; }}
if command -v setpriv >/dev/null 2>&1; then
  set -- setpriv --pdeathsig TERM --
fi
exec "$@" {command}
"""


def write_launcher(elf: Path, path: Path, link: str = "pty") -> Path:
    """Write (when changed) the launcher for ``elf`` (its link ``pty`` or ``dgram``) at
    ``path``; return it."""
    argv = qemu_command(elf.resolve(), link=link)
    cmd = " ".join('"$dev"' if a == "$dev" else a.replace("$dev", "${dev}") if "$dev" in a
                   else shlex.quote(a) for a in argv)
    if link == "dgram":
        fmt = {"link_text": "in datagrams on the LAN9118", "usage": "--dgram-fd N [--quiet]",
               "option": "--dgram-fd", "hint_link": "use --link dgram, or --firmware qemu-uart for a tty",
               "check": '\ncase "$dev" in *[!0-9]*) echo "orthosis-qemu: --dgram-fd takes a file '
                        'descriptor number, not $dev" >&2; exit 2 ;; esac'}
    else:
        fmt = {"link_text": "on UART0", "usage": "--device PATH [--quiet]", "option": "--device",
               "hint_link": "use --link pty, or --firmware qemu for the datagram link", "check": ""}
    text = _LAUNCHER.format(elf_name=elf.name, machine=MACHINE, qemu=QEMU, hint=INSTALL_HINT,
                            command=cmd, **fmt)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        tmp = path.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.chmod(0o755)
        tmp.replace(path)
    return path


def resolve_target(spec: str | Path, device: object = None) -> Path:
    """The launcher for ``qemu`` or ``qemu-uart`` (built when missing or stale, for ``device``: a
    joint count or a DeviceSpec, None the default profile's) or for a given ELF."""
    if spec in TARGETS:
        elf = build_qemu_firmware(name=str(spec), device=device)
        launcher = elf.parent / ("orthosis-qemu" if spec == "qemu" else "orthosis-qemu-uart")
    else:
        missing = missing_tools(need_compiler=False)
        if missing:
            raise FirmwareError(missing_message(missing))
        elf = Path(spec)
        if not elf.is_file():
            raise FirmwareError(f"firmware {spec}: no such ELF file (or use 'qemu' to build the port)")
        with elf.open("rb") as f:
            if f.read(4) != b"\x7fELF":
                raise FirmwareError(f"firmware {spec}: not an ELF file")
        key = hashlib.sha1(str(elf.resolve()).encode()).hexdigest()[:10]
        launcher = firmware_dir() / "build" / "qemu" / "launch" / f"{elf.stem}-{key}"
    return write_launcher(elf, launcher, elf_link(elf))


# -- what the port reports on its console -------------------------------------------------

_STATS = re.compile(r"orthosis: stats (.*)$")
_STATS_KEYS = {"steps", "controller", "step_counts", "step_counts_max", "count_hz", "stack", "rx_overruns",
               "bad_frames"}


@dataclass
class PortStats:
    """The last statistics line of the QEMU port (firmware/port/qemu/main.c)."""

    steps: int
    controller: int
    step_counts: int
    step_counts_max: int
    count_hz: int
    stack_used: int
    stack_size: int
    rx_overruns: int
    bad_frames: int

    def instructions(self, counts: float, shift: int = ICOUNT_SHIFT) -> float:
        """Guest instructions in ``counts`` of the port's counter under ``-icount shift``."""
        return counts * (1e9 / self.count_hz) / (1 << shift)

    @property
    def mean_instructions(self) -> float:
        return self.instructions(self.step_counts / self.steps) if self.steps else 0.0

    @property
    def max_instructions(self) -> float:
        return self.instructions(self.step_counts_max)


def parse_stats(lines: list[str] | str) -> PortStats | None:
    """The last ``orthosis: stats`` line among ``lines`` (or a log's text), or None."""
    if isinstance(lines, str):
        lines = lines.splitlines()
    for line in reversed(lines):
        m = _STATS.search(line)
        if not m:
            continue
        kv = dict(item.split("=", 1) for item in m.group(1).split() if "=" in item)
        if not kv.keys() >= _STATS_KEYS or not kv["bad_frames"].isdigit():
            continue  # cut short: QEMU was ended while the port was printing it
        used, _, size = kv["stack"].partition("/")
        return PortStats(int(kv["steps"]), int(kv["controller"]), int(kv["step_counts"]),
                         int(kv["step_counts_max"]), int(kv["count_hz"]), int(used), int(size),
                         int(kv["rx_overruns"]), int(kv["bad_frames"]))
    return None


def elf_size(elf: Path) -> dict[str, int]:
    """Flash and RAM use of ``elf`` from ``arm-none-eabi-size -A`` (bytes)."""
    tool = shutil.which("arm-none-eabi-size")
    if tool is None:
        raise FirmwareError(missing_message(["arm-none-eabi-size"]))
    out = subprocess.run([tool, "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sec = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[0].startswith(".") and parts[1].isdigit():
            sec[parts[0]] = int(parts[1])
    flash = sec.get(".text", 0) + sec.get(".ARM.exidx", 0) + sec.get(".data", 0)
    ram = sec.get(".data", 0) + sec.get(".bss", 0) + sec.get(".stack", 0)
    return {"text": sec.get(".text", 0), "data": sec.get(".data", 0), "bss": sec.get(".bss", 0),
            "stack": sec.get(".stack", 0), "flash": flash, "ram": ram}


def environment() -> dict[str, str]:
    """Tool versions, for the generated document."""
    out = {}
    for tool in (QEMU, ARM_CC):
        path = shutil.which(tool)
        if path:
            first = subprocess.run([path, "--version"], capture_output=True, text=True,
                                   check=False).stdout.splitlines()
            out[tool] = first[0] if first else "?"
    out["cpus"] = str(os.cpu_count())
    return out


# -- back to back: the ARM binary against the native one ----------------------------------

def compare_logs(native: Path, arm: Path) -> dict[str, float | int]:
    """What the ARM binary did differently from the native one on the same seeded run.

    Compares the commands (duty, or a torque-class device's D/A counts ``dac``: the ``dac_*``
    keys instead of ``duty_*``; enable, firmware state and faults) and the firmware's telemetry
    tick by tick; returns counts and largest differences."""
    import numpy as np

    from rig.recorder import read_log

    a, b = read_log(native).ticks, read_log(arm).ticks
    n = min(len(a), len(b))
    a, b = a[:n], b[:n]
    out_name = "duty" if "duty" in (a.dtype.names or ()) else "dac"  # the record's command field
    duty = np.abs(np.asarray(a[out_name], float) - np.asarray(b[out_name], float)).reshape(n, -1)
    tau = np.abs(np.asarray(a["tau_cmd"], float) - np.asarray(b["tau_cmd"], float))
    q = np.abs(np.asarray(a["q"], float) - np.asarray(b["q"], float))
    differing = duty.max(axis=1) > 0 if n else np.zeros(0, bool)
    return {
        "ticks": int(n),
        "length_differs": int(len(read_log(native).ticks) != len(read_log(arm).ticks)),
        f"{out_name}_ticks_differing": int(np.sum(differing)),
        f"first_{out_name}_difference_tick": int(np.argmax(differing)) if differing.any() else -1,
        f"{out_name}_max_abs_diff": float(duty.max()) if n else 0.0,
        "tau_cmd_max_abs_diff": float(tau.max()) if n else 0.0,
        "q_max_abs_diff_deg": float(np.degrees(q.max())) if n else 0.0,
        "enable_ticks_differing": int(np.sum(np.any(a["enable"] != b["enable"], axis=1))),
        "state_ticks_differing": int(np.sum(a["fw_state"] != b["fw_state"])),
        "faults_ticks_differing": int(np.sum(a["fw_faults"] != b["fw_faults"])),
    }


def run_elf(elf: Path, timeout: float = 120.0) -> str:
    """Run a self-ending ELF (semihosting SYS_EXIT) with the rig's options; return its console."""
    cmd = qemu_command(elf, "null")
    cmd[cmd.index("file:/dev/stderr")] = "stdio"
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    if res.returncode != 0:
        raise FirmwareError(f"{elf.name} under QEMU: exit status {res.returncode}: "
                            f"{res.stderr.strip()[-300:]}")
    return res.stdout


def libm_differences(elf_dir: Path) -> dict[str, dict[str, int]]:
    """newlib's sinf, cosf, expf on the ARM target against this host's libm, in ulps.

    Runs libm_check.elf (20 000 seeded inputs) and evaluates the same inputs
    with the host C library through ctypes: per function, the inputs, how
    many results differ and by how many units in the last place at most."""
    import ctypes
    import ctypes.util
    import struct

    libm = ctypes.CDLL(ctypes.util.find_library("m") or "libm.so.6")
    funcs = {}
    for name in ("sinf", "cosf", "expf"):
        f = getattr(libm, name)
        f.restype, f.argtypes = ctypes.c_float, [ctypes.c_float]
        funcs[name] = f

    def f32(word: str) -> float:
        return float(struct.unpack("<f", struct.pack("<I", int(word, 16)))[0])

    def u32(v: float) -> int:
        return int(struct.unpack("<I", struct.pack("<f", v))[0])

    out = {name: {"inputs": 0, "differing": 0, "max_ulp": 0} for name in funcs}
    for line in run_elf(elf_dir / "libm_check.elf").splitlines():
        w = line.split()
        if len(w) != 5:
            continue
        for name, arg, got in (("sinf", w[0], w[1]), ("cosf", w[0], w[2]), ("expf", w[3], w[4])):
            ulp = abs(u32(funcs[name](f32(arg))) - int(got, 16))  # same sign: ulps apart
            o = out[name]
            o["inputs"] += 1
            o["differing"] += ulp > 0
            o["max_ulp"] = max(o["max_ulp"], ulp)
    return out


#: one short run per controller: (controller, scenario it runs in)
DOC_CASES = (("PID", "lateral_bending"), ("SMC", "lateral_bending"),
             ("ASMC", "patient_push_fast"), ("FSMC", "fsmc_exo_sinusoid"))
DOC_SECONDS = 4.0


#: the rig's own link counters: they include the handshake, whose HELLO retries depend on how
#: long the firmware takes to boot (QEMU takes longer than the host binary)
RIG_COUNTERS = ("link_tx_frames", "link_rx_frames")


def ticks_identical(a: Path, b: Path) -> bool:
    """Every field of every tick record equal, bit for bit, but the rig's link counters,
    which may differ by a constant: the HELLOs sent before the firmware was up."""
    from rig.recorder import read_log

    ta, tb = read_log(a).ticks, read_log(b).ticks
    if len(ta) != len(tb):
        return False
    for f in ta.dtype.names or ():
        if f in RIG_COUNTERS:
            if len(ta) and len(set((ta[f] - tb[f]).tolist())) > 1:
                return False
        elif ta[f].tobytes() != tb[f].tobytes():
            return False
    return True


def _past(criterion: object, seconds: float) -> bool:
    """A criterion whose window reaches past the first ``seconds`` of the run."""
    window = getattr(criterion, "window", None)
    if window is None:
        return False
    lo, hi = window
    return bool(lo >= seconds or (hi is not None and hi > seconds))


def measure(out_dir: Path, seconds: float = DOC_SECONDS,
            cases: tuple[tuple[str, str], ...] = DOC_CASES) -> dict[str, object]:
    """Run every case natively and under QEMU; return sizes, statistics and differences."""
    from rig.loop import Run
    from rig.scenario import ControllerConfig, load_scenario

    elf = build_qemu_firmware()
    rows = []
    for ctl, scenario in cases:
        results = {}
        for fw in ("native", "qemu", "qemu-uart"):
            sc = load_scenario(scenario)
            if sc.controller.name != ctl:
                sc.controller = ControllerConfig(name=ctl, preset="tuned")
            sc.duration = seconds
            # the scenario's criteria that look past the shortened run would fail for that alone
            sc.criteria = [c for c in sc.criteria if not _past(c, seconds)]
            run = Run(sc, out_dir / f"{ctl}-{fw}", firmware=fw)
            res = run.execute()
            if res.error:
                raise FirmwareError(f"{ctl} on {fw}: {res.error}")
            results[fw] = (res, run.loop_seconds)
        (nat, nat_loop), (arm, arm_loop) = results["native"], results["qemu"]
        uart, uart_loop = results["qemu-uart"]
        stats = parse_stats((arm.out_dir / "firmware.stderr.log").read_text())
        if stats is None or stats.steps == 0:
            raise FirmwareError(f"{ctl}: the QEMU port reported no statistics")
        rows.append({
            "controller": ctl, "scenario": scenario, "seconds": seconds,
            "passed": (nat.passed, arm.passed),
            "rmse_deg": (nat.metrics["rmse_deg"], arm.metrics["rmse_deg"]),
            "diff": compare_logs(nat.log, arm.log),
            "identical_ticks": ticks_identical(nat.log, arm.log),
            "steps": stats.steps, "insn_mean": stats.mean_instructions,
            "insn_max": stats.max_instructions, "stack": stats.stack_used,
            "stack_size": stats.stack_size, "rx_overruns": stats.rx_overruns,
            "links_identical": ticks_identical(arm.log, uart.log),
            "rtf": (nat.sim_seconds / nat_loop, arm.sim_seconds / arm_loop, uart.sim_seconds / uart_loop),
            "rtt_p50_us": tuple((r.link.get("rtt_us") or {}).get("p50") for r in (nat, arm, uart)),
        })
    return {"size": elf_size(elf), "size_eth": elf_size(elf.parent / TARGETS["qemu"]), "rows": rows,
            "env": environment(), "libm": libm_differences(elf.parent)}


def render_doc(m: dict[str, object]) -> str:
    size = m["size"]
    size_eth = m["size_eth"]
    rows = m["rows"]
    env = m["env"]
    libm = m["libm"]
    assert isinstance(size, dict) and isinstance(size_eth, dict) and isinstance(rows, list)
    assert isinstance(env, dict)
    assert isinstance(libm, dict)
    budget = BOARD_CLOCK_HZ // 1000
    lines = [
        "# Firmware targets: the Cortex-M4F binary",
        "",
        "Generated by `python -m rig.targets` (docs/qemu.md explains the set-up); do not edit.",
        f"Emulator: {env.get(QEMU, '?')}, machine `{MACHINE}`, `-icount shift={ICOUNT_SHIFT},sleep=on`; "
        f"compiler: {env.get(ARM_CC, '?')}; {env.get('cpus', '?')} host CPUs.",
        "",
        f"## Memory against the {BOARD_NAME} (arm-none-eabi-size -A)",
        "",
        "| | bytes | of the board's | share |",
        "|---|---:|---:|---:|",
        f"| flash (.text + .ARM.exidx + .data load image) | {size['flash']} | {BOARD_FLASH} | "
        f"{100 * size['flash'] / BOARD_FLASH:.1f} % |",
        f"| RAM (.data + .bss + {size['stack']} B stack) | {size['ram']} | {BOARD_RAM} | "
        f"{100 * size['ram'] / BOARD_RAM:.1f} % |",
        "",
        "The linker script (firmware/port/qemu/mps2-an386.ld) is cut to the board's 1 MB / 256 KB,",
        "so a firmware that would not fit fails to link. The figures are those of orthosis.elf, the",
        "build with the board's UART0 link; orthosis-eth.elf (the LAN9118 link, for emulation) uses "
        f"{size_eth['flash']} B of flash and {size_eth['ram']} B of RAM.",
        "",
        "## Per controller: cost of a control step, stack, and agreement with the native binary",
        "",
        f"Each case runs {rows[0]['seconds'] if rows else DOC_SECONDS:g} simulated s in lockstep, once with "
        "the native (x86-64) firmware and once with the ARM binary under QEMU (`--firmware qemu`, the",
        "link in datagrams on the LAN9118), same seed; a third run, the ARM binary on UART0 (`--firmware",
        "qemu-uart`, the board's link), gives the speed of that link and must agree with the second.",
        "Instructions per step: the port times `fw_on_message()` of every SENSOR that produced a COMMAND",
        f"on its 25 MHz counter, which under icount advances {1 << ICOUNT_SHIFT} ns per instruction; the",
        f"budget is {budget} cycles (120 MHz, 1 kHz control).",
        "",
        "| controller | scenario | steps counted | instructions/step mean | max | of budget (max) |"
        " stack high-water | verdict native / ARM | RMSE q1 native / ARM (deg) |",
        "|---|---|---:|---:|---:|---:|---:|---|---|",
    ]
    for r in rows:
        rn, ra = r["rmse_deg"]
        pn, pa = r["passed"]
        lines.append(
            f"| {r['controller']} | {r['scenario']} | {r['steps']} | {r['insn_mean']:.0f} | "
            f"{r['insn_max']:.0f} | {100 * r['insn_max'] / budget:.1f} % | {r['stack']} of "
            f"{r['stack_size']} B | {'pass' if pn else 'FAIL'} / {'pass' if pa else 'FAIL'} | "
            f"{rn[0]:.4f} / {ra[0]:.4f} |")
    lines += [
        "",
        "| controller | tick records identical (*) | ticks with a different duty | largest duty difference |"
        " largest tau_cmd difference (N.m) | largest q difference (deg) | state/fault ticks differing |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        d = r["diff"]
        lines.append(
            f"| {r['controller']} | {'yes' if r['identical_ticks'] else 'no'} | "
            f"{d['duty_ticks_differing']} of {d['ticks']} | {d['duty_max_abs_diff']:.3g} | "
            f"{d['tau_cmd_max_abs_diff']:.3g} | {d['q_max_abs_diff_deg']:.3g} | "
            f"{d['state_ticks_differing']} / {d['faults_ticks_differing']} |")
    lines += [
        "",
        "(*) every field of every tick bit for bit, but the rig's link frame counters, which differ",
        "by a constant: the HELLOs the rig repeated while QEMU was booting.",
        "",
        "The two links of the ARM binary (LAN9118 datagrams, UART0 bytes) give identical tick records: "
        + ", ".join(f"{r['controller']} {'yes' if r['links_identical'] else 'NO'}" for r in rows) + ".",
        "",
        "### Why they differ, and by how much",
        "",
        "Both targets compute in IEEE-754 single precision with round-to-nearest: x86-64 in SSE",
        "registers (no excess precision), the Cortex-M4F in its FPv4-SP unit with denormals kept",
        "(FPSCR.FZ = 0). `-std=c99` turns floating-point contraction off, so neither compiler fuses a",
        "multiply and an add. +, -, *, / and sqrtf are therefore bit-identical. What differs is the C",
        "library: the ARM binary links newlib's sinf, cosf and expf, the host binary glibc's. On the same",
        "20 000 seeded inputs (firmware/port/qemu/libm_check.c):",
        "",
        "| function | inputs | results differing | largest difference |",
        "|---|---:|---:|---:|",
    ]
    for name, o in libm.items():
        share = 100 * o["differing"] / max(o["inputs"], 1)
        lines.append(f"| {name} | {o['inputs']} | {o['differing']} ({share:.1f} %) | {o['max_ulp']} ulp |")
    lines += [
        "",
        "One ulp of a float is 6e-8 relative. The model's gravity (sinf, cosf), the trajectory's sigmoid",
        "and cosine shape and the impedance weight (expf) feed every step, so the two binaries compute",
        "torques that differ in their last bit now and then; most of those vanish in the COMMAND's",
        "quantisation (duty in steps of 1e-4). A controller that integrates them (the FSMC's adaptive",
        "gains) carries them forward until one crosses a quantisation step, and its switching term then",
        "amplifies the difference in the closed loop: the trajectories part but both stay within the",
        "scenario's criteria, as the verdict column shows (the criteria whose windows lie within the",
        f"first {DOC_SECONDS:g} s each case runs).",
        "",
        "## Speed of the loop",
        "",
        "| controller | lockstep real-time factor native / ARM LAN9118 / ARM UART0 |"
        " round trip p50 native / ARM LAN9118 / ARM UART0 (us) |",
        "|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['controller']} | {' / '.join(f'{f:.2f}' for f in r['rtf'])} | "
                     f"{' / '.join(str(t if t is None else round(t)) for t in r['rtt_p50_us'])} |")
    lines += [
        "",
        "Wall-clock figures depend on the host and its load; sizes, stack and the agreement columns do",
        "not (docs/qemu.md, \"Speed\", has the measurements and where the time goes). The instruction",
        "counts vary a little from run to run: a step also counts the receive interrupt that lands",
        "inside it (the next SENSOR's datagram), and when that arrives depends on the host.",
        "",
        "## What the instruction count does not capture",
        "",
        "It counts instructions, not cycles. On the board a step also pays flash wait states (at",
        "120 MHz the TM4C1294's flash needs 5, per its datasheet's MEMTIM0 table, partly hidden by the",
        "prefetch buffer), the FPU's latencies (VDIV.F32 and VSQRT.F32 take 14 cycles, VLDR 2: Cortex-M4",
        "TRM, ARM DDI 0439B, section 7.2.3), pipeline refills on taken branches, and the 12-cycle",
        "interrupt entry (more when FPU context is stacked); QEMU models none of these. Software double",
        "arithmetic (the FPU is single precision) is counted, as instructions. Read the budget column",
        "as a lower bound on the share of the 1 ms a step needs, not as its cycle count.",
        "",
    ]
    return "\n".join(lines)


DOC = Path(__file__).resolve().parents[1] / "docs" / "firmware-targets.md"


def main(argv: list[str] | None = None) -> int:
    import argparse
    import sys
    import tempfile

    ap = argparse.ArgumentParser(prog="python -m rig.targets",
                                 description="Measure the Cortex-M4F binary under QEMU and write "
                                             "docs/firmware-targets.md.")
    ap.add_argument("--doc", default=str(DOC))
    ap.add_argument("--seconds", type=float, default=DOC_SECONDS)
    ap.add_argument("--out", default=None, help="where the runs go (default: a temporary directory)")
    args = ap.parse_args(argv)
    try:
        if args.out:
            m = measure(Path(args.out), args.seconds)
        else:
            with tempfile.TemporaryDirectory() as tmp:
                m = measure(Path(tmp), args.seconds)
    except FirmwareError as err:
        sys.stderr.write(f"rig.targets: {err}\n")
        return 1
    Path(args.doc).write_text(render_doc(m))
    sys.stderr.write(f"wrote {args.doc}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
