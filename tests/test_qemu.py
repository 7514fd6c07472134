"""The Cortex-M4F binary in the loop (issue 16): built with the ARM toolchain,
run under qemu-system-arm (mps2-an386), closed in lockstep by the rig.

Skipped, with the packages named, where the toolchain or QEMU is missing
(.ci/run installs them). The runs are short (2 simulated s): under QEMU the
loop runs below real time on a loaded two-core machine.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

from rig import Run, load_scenario, read_log, targets
from rig.errors import FirmwareBuildError, FirmwareError
from rig.processes import FIRMWARE_DIR, FirmwareProcess, resolve_firmware
from rig.scenario import ControllerConfig, Scenario

MISSING = targets.missing_tools()
needs_qemu = pytest.mark.skipif(
    bool(MISSING), reason=f"QEMU tests need {', '.join(MISSING)}: apt-get install {targets.PACKAGES}")

SECONDS = 2.0


def scenario(name: str = "lateral_bending", seconds: float = SECONDS,
             controller: str | None = None) -> Scenario:
    sc = load_scenario(name)
    sc.duration = seconds
    if controller is not None and sc.controller.name != controller:
        sc.controller = ControllerConfig(name=controller, preset="tuned")
    return sc


def gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except OSError:
        return True
    return state == "Z"


# -- without the toolchain ----------------------------------------------------------------

def test_missing_toolchain_is_one_clear_line(monkeypatch: pytest.MonkeyPatch,
                                             capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from rig.cli import main

    monkeypatch.setattr(shutil, "which", lambda _name: None)
    with pytest.raises(FirmwareBuildError, match="apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi "
                                                 "qemu-system-arm"):
        resolve_firmware("qemu")
    code = main(["run", "--firmware", "qemu", "--duration", "0.1", "--out", str(tmp_path), "--no-figures"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err[-1].startswith("rig: error: --firmware qemu needs qemu-system-arm and arm-none-eabi-gcc")
    assert "qemu-system-arm" in err[-1] and "Traceback" not in "\n".join(err)


def test_a_file_that_is_not_an_elf_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(targets, "missing_tools", lambda need_compiler=True: [])
    f = tmp_path / "firmware.elf"
    f.write_text("not an ELF")
    with pytest.raises(FirmwareError, match="not an ELF file"):
        resolve_firmware(str(f))
    with pytest.raises(FirmwareError, match="no such ELF file"):
        resolve_firmware(str(tmp_path / "absent.elf"))


def test_datagram_framing_splits_long_writes_and_ignores_padding_and_strangers() -> None:
    from firmware_link import dgram_link as dg

    data = bytes(range(256)) * 7  # 1792 bytes: two datagrams
    frames = dg.wrap(data)
    assert len(frames) == 2 and all(len(f) <= dg.HEADER_LEN + dg.MAX_PAYLOAD for f in frames)
    assert b"".join(dg.unwrap(f) for f in frames) == data
    padded = dg.wrap(b"\x01\x02")[0] + bytes(60)  # QEMU pads short frames: the length field wins
    assert dg.unwrap(padded) == b"\x01\x02"
    assert dg.unwrap(b"\xff" * 12 + b"\x08\x00" + b"\x00\x02ab") == b""  # IPv4, not ours
    assert dg.unwrap(b"\x00" * 10) == b""


def test_datagram_link_is_refused_for_firmware_that_does_not_speak_it(
        capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from rig.cli import main
    from rig.processes import firmware_link_url

    assert firmware_link_url("qemu", "pty") == "dgram"  # the default link of --firmware qemu
    assert firmware_link_url("qemu-uart", "pty") == "pty"
    assert firmware_link_url("native", "can") == "can"
    with pytest.raises(FirmwareError, match="speaks the datagram link only"):
        firmware_link_url("qemu", "can")
    code = main(["run", "--link", "dgram", "--duration", "0.1", "--out", str(tmp_path), "--no-figures"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "Traceback" not in "\n".join(err)
    assert err[-1].startswith("rig: error: --link dgram: firmware native does not speak the datagram link")


def test_stats_line_parsing_converts_counts_to_instructions() -> None:
    st = targets.parse_stats([
        "orthosis: hello at tick 0 (faults 0x0000)",
        "orthosis: stats steps=10 controller=2 step_counts=2500 step_counts_max=400 count_hz=25000000 "
        "stack=712/8192 rx_overruns=0 bad_frames=1",
        "qemu-system-arm: terminating on signal 15",
        "orthosis: stats steps=20 controller=2 step_counts=5000 step_co",  # cut short by the end
    ])
    assert st is not None
    assert (st.steps, st.controller, st.stack_used, st.stack_size, st.bad_frames) == (10, 2, 712, 8192, 1)
    # 250 counts of 40 ns = 10 us; at 2**3 ns an instruction that is 1250 instructions
    assert st.mean_instructions == pytest.approx(1250.0)
    assert st.max_instructions == pytest.approx(2000.0)
    assert targets.parse_stats(["nothing here"]) is None


# -- with the toolchain -------------------------------------------------------------------

@pytest.fixture(scope="module")
def elf() -> Path:
    if MISSING:
        pytest.skip(f"QEMU tests need {', '.join(MISSING)}: apt-get install {targets.PACKAGES}")
    return targets.build_qemu_firmware()


@needs_qemu
def test_elf_is_hard_float_cortex_m4_built_with_the_host_warnings(elf: Path) -> None:
    attrs = subprocess.run(["arm-none-eabi-readelf", "-A", str(elf)], capture_output=True, text=True,
                           check=True).stdout
    assert "Tag_ABI_VFP_args: VFP registers" in attrs  # hard-float calling convention
    assert "Tag_FP_arch: VFPv4-D16" in attrs and "Tag_ABI_HardFP_use: SP only" in attrs
    assert "Tag_CPU_arch: v7E-M" in attrs and "Tag_CPU_arch_profile: Microcontroller" in attrs
    cmd = subprocess.run(["make", "-s", "-n", "-B", "-C", str(FIRMWARE_DIR), "qemu"], capture_output=True,
                         text=True, check=True).stdout
    compiles = [ln for ln in cmd.splitlines() if " -c " in ln and "core/fw.c" in ln]
    assert compiles, cmd[:2000]
    for flag in ("-Wall", "-Wextra", "-Werror", "-Wconversion", "-Wpedantic", "-mcpu=cortex-m4",
                 "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"):
        assert flag in compiles[0].split()
    size = targets.elf_size(elf)
    assert 0 < size["flash"] < targets.BOARD_FLASH and 0 < size["ram"] < targets.BOARD_RAM


FUSED = ("vfma", "vfms", "vfnma", "vfnms", "vmla", "vmls", "vnmla", "vnmls")


@needs_qemu
def test_no_fused_multiply_add_outside_libm(elf: Path) -> None:
    """-std=c99 keeps contraction off: the core's arithmetic rounds every operation, as on x86-64;
    the fused multiply-adds in the binary are newlib's (docs/firmware-targets.md)."""
    dis = subprocess.run(["arm-none-eabi-objdump", "-d", str(elf)], capture_output=True, text=True,
                         check=True).stdout
    fused: set[str] = set()
    func = ""
    for line in dis.splitlines():
        if line.endswith(">:"):
            func = line.split("<", 1)[1][:-2]
        elif any(f"\t{op}" in line for op in FUSED):
            fused.add(func)
    assert fused, "expected newlib's own fused operations"
    assert all(f.startswith("__") for f in fused), fused


@needs_qemu
def test_instruction_count_proxy_is_calibrated(elf: Path) -> None:
    """A loop of 200 000 known instructions, timed on the port's clock under the rig's icount."""
    out = targets.run_elf(elf.parent / "calib.elf")  # ends through semihosting SYS_EXIT, status 0
    kv = dict(p.split("=") for p in out.split("calib ", 1)[1].split())
    st = targets.PortStats(0, 0, 0, 0, targets.COUNT_HZ, 0, 0, 0, 0)
    timing = st.instructions(int(kv["empty_counts"]))  # two clock reads: about 20 instructions
    assert 0 < timing < 50
    # within the few instructions that set the loop up
    assert st.instructions(int(kv["counts"])) - timing == pytest.approx(int(kv["instructions"]), abs=10)


@pytest.fixture(scope="module")
def pid_runs(tmp_path_factory: pytest.TempPathFactory, elf: Path) -> dict[str, object]:
    out = tmp_path_factory.mktemp("qemu-pid")
    return {fw: Run(scenario(), out / fw, firmware=fw).execute() for fw in ("native", "qemu", "qemu-uart")}


@needs_qemu
def test_the_two_links_give_the_same_run(pid_runs: dict) -> None:  # type: ignore[type-arg]
    """The datagram link (LAN9118) and the board's UART0 carry the same bytes to the same
    firmware: every tick record is equal bit for bit; the datagram one is the faster."""
    eth, uart = pid_runs["qemu"], pid_runs["qemu-uart"]
    assert eth.error is None and uart.error is None, (eth.error, uart.error)
    assert "datagrams on the LAN9118" in (eth.out_dir / "firmware.stderr.log").read_text()
    assert "serial on UART0" in (uart.out_dir / "firmware.stderr.log").read_text()
    assert targets.ticks_identical(eth.log, uart.log)
    assert eth.link["rtt_us"]["p50"] < uart.link["rtt_us"]["p50"]


@needs_qemu
def test_default_scenario_passes_on_the_arm_binary(pid_runs: dict) -> None:  # type: ignore[type-arg]
    arm, nat = pid_runs["qemu"], pid_runs["native"]
    assert arm.error is None, arm.error
    assert arm.passed and nat.passed, (arm.failures, nat.failures)
    assert arm.ticks == nat.ticks == round(SECONDS * 1000)
    assert arm.firmware is not None and arm.firmware.version == nat.firmware.version
    assert arm.link["bad_frames"] == 0 and arm.link["drops"] == 0
    assert arm.metrics["rmse_deg"] == pytest.approx(nat.metrics["rmse_deg"], abs=1e-3)


@needs_qemu
def test_command_stream_equals_the_native_binary(pid_runs: dict) -> None:  # type: ignore[type-arg]
    """Back to back: the same COMMAND stream within the float differences of the two targets."""
    from firmware_link import load_catalogue

    duty_lsb = load_catalogue()["COMMAND"].scale("duty1", 1)
    d = targets.compare_logs(pid_runs["native"].log, pid_runs["qemu"].log)
    assert d["ticks"] == round(SECONDS * 1000) and not d["length_differs"]
    assert d["duty_max_abs_diff"] <= duty_lsb + 1e-12
    assert d["state_ticks_differing"] == d["faults_ticks_differing"] == d["enable_ticks_differing"] == 0
    assert d["q_max_abs_diff_deg"] < 1e-3


@needs_qemu
def test_port_reports_steps_stack_and_no_overruns(pid_runs: dict) -> None:  # type: ignore[type-arg]
    res = pid_runs["qemu"]
    text = (res.out_dir / "firmware.stderr.log").read_text()
    assert "orthosis: config accepted at tick 0" in text
    st = targets.parse_stats(text)
    assert st is not None and st.steps >= 1000  # a line every 1000 steps
    assert st.controller == 0  # PID
    assert 0 < st.stack_used < st.stack_size  # from the painted stack
    assert st.rx_overruns == 0 and st.bad_frames == 0
    assert 100 < st.mean_instructions <= st.max_instructions < 120_000  # within 1 ms at 120 MHz


@needs_qemu
def test_asmc_command_stream_equals_the_native_binary(tmp_path: Path) -> None:
    """ASMC with the impedance weight (expf) and the Kalman filter: libm on both sides."""
    from firmware_link import load_catalogue

    res = {fw: Run(scenario("patient_push_fast", 1.5), tmp_path / fw, firmware=fw).execute()
           for fw in ("native", "qemu")}
    assert res["qemu"].error is None and res["native"].error is None
    d = targets.compare_logs(res["native"].log, res["qemu"].log)
    duty_lsb = load_catalogue()["COMMAND"].scale("duty1", 1)
    assert d["duty_max_abs_diff"] <= duty_lsb + 1e-12
    assert d["state_ticks_differing"] == d["faults_ticks_differing"] == 0


@needs_qemu
@pytest.mark.parametrize("target", ["qemu", "qemu-uart"])
def test_same_seed_same_log_twice_under_qemu(tmp_path: Path, target: str) -> None:
    """Every tick bit for bit; only the rig's frame counters may be offset by the handshake's
    HELLO retries, which depend on how fast QEMU boots (the events must match too)."""
    runs = [Run(scenario(seconds=1.0), tmp_path / f"r{i}", firmware=target).execute() for i in range(2)]
    assert all(r.error is None for r in runs)
    assert targets.ticks_identical(runs[0].log, runs[1].log)
    events = [read_log(r.log).events for r in runs]
    assert events[0] == events[1]


@needs_qemu
def test_link_faults_act_the_same_on_both_links(tmp_path: Path) -> None:
    """Corrupted, duplicated and babbled bytes reach the firmware's decoder alike whether
    they come a byte at a time (UART0) or in datagrams (LAN9118): the same run, bit for bit."""
    from rig.faults import parse_fault

    faults = ["link:corrupt=0.05@0.2s-0.6s", "link:duplicate=0.05@0.3s-0.7s", "link:babble=3@0.8s-0.9s"]
    res = {fw: Run(scenario(seconds=1.2), tmp_path / fw, firmware=fw,
                   faults=[parse_fault(f) for f in faults]).execute() for fw in ("qemu", "qemu-uart")}
    assert all(r.error is None for r in res.values()), {k: r.error for k, r in res.items()}
    for r in res.values():  # the faults reached the firmware's decoder
        st = targets.parse_stats((r.out_dir / "firmware.stderr.log").read_text())
        assert st is not None and st.bad_frames > 0
    assert targets.ticks_identical(res["qemu"].log, res["qemu-uart"].log)


def test_tick_comparison_catches_a_difference(pid_runs: dict, tmp_path: Path) -> None:  # type: ignore[type-arg]
    """The comparison above can fail: the native run against a run with another seed."""
    sc = scenario()
    sc.seed += 1
    other = Run(sc, tmp_path, firmware="native").execute()
    assert not targets.ticks_identical(pid_runs["native"].log, other.log)
    assert targets.ticks_identical(pid_runs["native"].log, pid_runs["native"].log)


@needs_qemu
@pytest.mark.parametrize("name", ["orthosis.elf", "orthosis-eth.elf"])
def test_elf_path_runs_and_qemu_is_the_process(tmp_path: Path, elf: Path, name: str) -> None:
    """Any ELF runs on the link it was built for (UART0, or the LAN9118's datagrams)."""
    run = Run(scenario(seconds=0.5), tmp_path, firmware=str(elf.parent / name))
    res = run.execute()
    assert res.error is None and res.ticks == 500
    assert run.proc is not None and gone(run.proc.pid)
    assert "/build/qemu/launch/orthosis-" in run.proc.argv[0]
    assert run.proc.argv[1] == ("--dgram-fd" if name == "orthosis-eth.elf" else "--device")


@needs_qemu
@pytest.mark.parametrize("target", ["qemu", "qemu-uart"])
def test_the_arm_binary_conforms_on_either_link(target: str, elf: Path) -> None:
    """rig conform --firmware qemu: every protocol and safety rule, over datagrams and over UART0
    (the suite's no-orphan check sees that no QEMU is left behind)."""
    from rig.conform import conform

    report = conform(firmware=target)
    assert report["passed"] is True, [r for r in report["requirements"] if not r["passed"]]


@needs_qemu
def test_launcher_refuses_the_other_link_in_one_line(elf: Path) -> None:
    cases = (("qemu", "--device", "--link dgram"), ("qemu-uart", "--dgram-fd", "--link pty"))
    for target, wrong, hint in cases:
        res = subprocess.run([str(resolve_firmware(target)), wrong, "x"], capture_output=True, text=True,
                             check=False, timeout=10)
        assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
        assert f"unsupported option {wrong}" in res.stderr and hint in res.stderr
    res = subprocess.run([str(resolve_firmware("qemu")), "--dgram-fd", "3 -S"], capture_output=True,
                         text=True, check=False, timeout=10)  # nothing but a number reaches QEMU's options
    assert res.returncode == 2 and "--dgram-fd takes a file descriptor number" in res.stderr


@needs_qemu
def test_stalled_emulator_is_detected_and_ended(tmp_path: Path) -> None:
    sc = scenario(seconds=2.0)
    sc.firmware.command_timeout_s = 0.3
    run = Run(sc, tmp_path, firmware="qemu", firmware_actions=[(0.5, FirmwareProcess.suspend)])
    res = run.execute()
    assert res.error is not None and "stopped answering" in res.error
    assert read_log(res.log).events[-1]["reason"] == "firmware_stalled"
    assert run.proc is not None and gone(run.proc.pid)


@needs_qemu
def test_killed_emulator_ends_the_run_cleanly(tmp_path: Path) -> None:
    run = Run(scenario(seconds=2.0), tmp_path, firmware="qemu",
              firmware_actions=[(0.5, lambda p: p.proc.kill())])
    res = run.execute()
    assert res.error is not None and "the firmware exited at tick 500" in res.error
    assert res.firmware_exit == -9
    assert run.proc is not None and gone(run.proc.pid)


@needs_qemu
@pytest.mark.parametrize("target", ["qemu", "qemu-uart"])
def test_qemu_dies_with_the_rig(elf: Path, target: str) -> None:
    """The launcher execs QEMU under setpriv --pdeathsig: a SIGKILLed rig leaves nothing behind,
    on either link."""
    import select
    import sys

    if shutil.which("setpriv") is None:
        pytest.skip("setpriv (util-linux) is not installed")
    launcher = resolve_firmware(target)
    if target == "qemu":  # the datagram link: QEMU inherits one end of a connected UDP pair
        link = ("import socket\n"
                "a, b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM), "
                "socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n"
                "a.bind(('127.0.0.1', 0)); b.bind(('127.0.0.1', 0))\n"
                "a.connect(b.getsockname()); b.connect(a.getsockname())\n"
                "fd = b.fileno(); os.set_inheritable(fd, True)\n"
                "args = ['--dgram-fd', str(fd)]\n")
    else:
        link = "m, s = os.openpty()\nargs = ['--device', os.ttyname(s)]\nfd = s\n"
    # a stand-in rig: starts the firmware, waits for its banner, prints its pid, then hangs
    code = ("import os, subprocess, threading\n" + link +
            f"p = subprocess.Popen([{str(launcher)!r}, *args], pass_fds=(fd,),"
            " stderr=subprocess.PIPE, text=True)\n"
            "for line in p.stderr:\n"
            "    if line.startswith('orthosis: firmware'):\n"
            "        break\n"
            "print(p.pid, flush=True)\n"
            "threading.Event().wait()\n")
    rig = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert rig.stdout is not None
    child = int(rig.stdout.readline())
    assert Path(f"/proc/{child}/cmdline").read_bytes().startswith(b"qemu-system-arm")  # exec'd
    pidfd = os.pidfd_open(child)
    try:
        rig.kill()
        rig.wait()
        readable, _, _ = select.select([pidfd], [], [], 20.0)  # a deadline, not a sleep
        assert readable, f"QEMU {child} outlived the rig"
    finally:
        os.close(pidfd)
        rig.stdout.close()


@needs_qemu
def test_the_targets_differ_only_in_libm_and_by_one_ulp(elf: Path) -> None:
    """newlib's sinf/cosf/expf against the host's: some last bits differ, never more."""
    diff = targets.libm_differences(elf.parent)
    for name in ("sinf", "cosf", "expf"):
        assert diff[name]["inputs"] == 20_000
        assert diff[name]["max_ulp"] <= 1, diff


def test_the_run_header_names_the_link_that_is_opened() -> None:
    """`rig run --firmware qemu` opens the datagram link although --link defaults to pty: the header
    says which one the run uses, not only what was asked for."""
    from rig.cli import _link_shown

    assert _link_shown("qemu", "pty") == "dgram"
    assert _link_shown("qemu-uart", "pty") == "pty"
    assert _link_shown(None, "can") == "can"
    assert _link_shown("inproc", "pty").startswith("inproc")
    assert _link_shown("native", "dgram") == "dgram"  # refused by the run itself, with its reason


@needs_qemu
def test_rig_bench_runs_on_the_arm_binary(elf: Path) -> None:
    """`rig bench --firmware qemu`, the issue's measurement, runs through and names its firmware."""
    from rig.bench import format_bench, run_bench

    r = run_bench(seconds=0.3, firmware="qemu", realtime_seconds=0, rss_minutes=0, doc=None)
    assert r["firmware"] == "qemu" and r["real_time_factor"] > 0
    # the exoskeleton runs on its own 7-joint ARM build, and in process
    assert r["exo_real_time_factor"] > 0 and r["exo_inproc_real_time_factor"] > 0
    out = format_bench(r)
    assert "firmware qemu" in out.splitlines()[1] and "exoskeleton (exo_shoulder_rotation)" in out
    assert "on qemu" in out


@needs_qemu
@pytest.mark.parametrize("name", ["exo_shoulder_rotation", "one_joint_swing"])
def test_a_device_of_another_joint_count_runs_on_its_own_arm_build(tmp_path: Path, name: str) -> None:
    """The ARM build takes the device as the host build does (make qemu NJ=.. DRIVES=.. FT=1
    DEADMAN=1 into build/qemu-<tag>): the exoskeleton (7 torque joints, the F/T sensor, the
    dead-man) and the one-joint example run under QEMU with the native binary's commands."""
    from firmware_link.catalogue import catalogue_for
    from firmware_link.devicecat import DeviceSpec
    from rig.scenario import SCENARIO_DIR
    from virtual_device import device_spec, load_profile

    sc = scenario(str(SCENARIO_DIR / f"{name}.toml"), 0.5)
    spec = DeviceSpec(*device_spec(load_profile(sc.profile)))
    launcher = resolve_firmware("qemu", spec)
    assert launcher.parent == FIRMWARE_DIR / "build" / f"qemu-{spec.tag}"
    res = {fw: Run(sc, tmp_path / fw, firmware=fw).execute() for fw in ("native", "qemu")}
    assert res["qemu"].error is None and res["qemu"].passed, res["qemu"].failures
    assert res["qemu"].ticks == 500
    d = targets.compare_logs(res["native"].log, res["qemu"].log)
    out = "dac" if "torque" in spec.drives else "duty"
    lsb = 0.0 if out == "dac" else catalogue_for(spec)["COMMAND"].scale("duty1", 1) + 1e-12  # D/A: integers
    assert d[f"{out}_max_abs_diff"] <= lsb
    assert d["state_ticks_differing"] == d["faults_ticks_differing"] == d["enable_ticks_differing"] == 0
