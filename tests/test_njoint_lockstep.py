"""The lockstep loop, the tick path and the recorder closed around an N-joint device (issue 15).

The firmware is a stand-in written here in Python (as tests/fakefw.py is for the orthosis): it
runs behind an in-process serial link on the catalogue generated for N joints
(firmware_link.catalogue.catalogue_for_joints), reads each SENSOR's pot counts, holds every joint
at its own target with a proportional controller, and answers TELEM_REF, TELEM_CTRL, COMMAND as
docs/protocol.md says. The device and plant are minimal stand-ins too (a DC motor model and an
inertia per joint): what is tested is the rig's path for N joints, not the physics.

A real N-joint device and firmware (njdev's profile and models, njfw's NJ build) close the same
loop through rig.Run; this test needs neither.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from firmware_link.catalogue import Catalogue, catalogue_for_joints
from firmware_link.framing import FrameDecoder, encode_frame
from firmware_link.links import StreamLink
from rig.criteria import parse_criterion
from rig.faults import FaultSet, parse_fault, when_signals
from rig.lockstep import run_lockstep
from rig.protocol_monitor import ProtocolMonitor
from rig.recorder import LOG_FORMAT, Recorder, read_log
from rig.tickpath import TickPath, TickPathError

RATE = 1000
DT = 1.0 / RATE
COUNTS_PER_DEG = 20.0  # the stand-in pots: 2048 counts at 0 deg, 20 counts a degree
KP = 0.05  # duty per degree of error


def _target_deg(j: int) -> float:
    """Joint j's (0-based) set point: distinct per joint, both signs."""
    return (4.0 + 2.0 * j) * (-1) ** j


def _counts(q_rad: float) -> int:
    return max(0, min(4095, round(2048 + math.degrees(q_rad) * COUNTS_PER_DEG)))


class _Motor:
    def __init__(self) -> None:
        self.current = 0.0

    def step(self, v: float, coast: bool, dq: float) -> float:
        self.current = (v - 0.2 * dq) / 2.0  # 2 ohm, 0.2 V s/rad back-EMF
        return 0.05 * self.current


class _Bridge:
    def output(self, duty: float, enabled: bool) -> tuple[float, bool]:
        return (12.0 * duty if enabled else 0.0), not enabled


class _Joint:
    def __init__(self) -> None:
        self.motor, self.bridge = _Motor(), _Bridge()


class _Device:
    def __init__(self, n: int) -> None:
        self.joints = [_Joint() for _ in range(n)]

    def sample(self, q: tuple[float, ...]) -> tuple[int, ...]:
        return (tuple(_counts(x) for x in q)
                + tuple(max(0, min(4095, round(2048 + 400 * j.motor.current))) for j in self.joints))

    def status_bits(self) -> int:
        return 0


class _Plant:
    """An inertia of 1e-3 kg m^2 with viscous damping per joint."""

    def __init__(self, n: int) -> None:
        self.q = (0.0,) * n
        self.dq = (0.0,) * n
        self.tau_ext = (0.0,) * n
        self.tau_friction = (0.0,) * n
        self.ee = (0.0, 0.0, 0.0)

    def step(self, tau: tuple[float, ...]) -> None:
        dq = tuple(w + DT * (t - 0.01 * w) / 1e-3 for w, t in zip(self.dq, tau, strict=True))
        self.q = tuple(x + DT * w for x, w in zip(self.q, dq, strict=True))
        self.dq = dq


class _Traj:
    def __init__(self, n: int) -> None:
        self.ref = tuple(math.radians(_target_deg(j)) for j in range(n))

    def position(self, t: float) -> tuple[float, ...]:
        return self.ref


class StandInLink(StreamLink):
    """An in-process serial link whose other end is a Python firmware for the catalogue's N joints:
    each SENSOR (or CLOCK) is answered at once, inside the rig's write."""

    def __init__(self, cat: Catalogue) -> None:
        super().__init__(cat)
        self.n = n = cat.n_joints
        self._fw_rx = FrameDecoder(cat.lengths)
        self._out = bytearray()
        self.sensor, self.clock = cat["SENSOR"], cat["CLOCK"]
        self.cmd, self.tref, self.tctrl = cat["COMMAND"], cat["TELEM_REF"], cat["TELEM_CTRL"]
        self.duty_raw = [self.cmd.raw(f"duty{j + 1}", 0.0) for j in range(n)]
        #: tick -> the duties (physical) the stand-in commanded
        self.commanded: dict[int, tuple[float, ...]] = {}
        self.q_d_raw = [self.tref.raw(f"q_d{j + 1}", _target_deg(j)) for j in range(n)]

    def answer_possible(self) -> bool:
        return False  # it answers inside the rig's writes, or never

    def _write(self, data: bytes) -> None:
        for mid, payload in self._fw_rx.feed(data):
            if mid == self.sensor.frame_id:
                c = self.sensor.decode(payload)
                tick, pots = int(c[0]), c[2:2 + self.n]
                duties = []
                for j, count in enumerate(pots):
                    err = _target_deg(j) - (count - 2048) / COUNTS_PER_DEG
                    duties.append(max(-1.0, min(1.0, KP * err)))
                self._answer(tick, duties)
            elif mid == self.clock.frame_id:  # no new sample: hold the last command
                self._answer(int(self.clock.decode(payload)[0]), None)

    def _answer(self, tick: int, duties: list[float] | None) -> None:
        n = self.n
        if duties is not None:
            self.duty_raw = [self.cmd.raw(f"duty{j + 1}", d) for j, d in enumerate(duties)]
        self.commanded[tick] = tuple(self.cmd.scale(f"duty{j + 1}", r) for j, r in enumerate(self.duty_raw))
        self._out += encode_frame(self.tref.frame_id, self.tref.encode(tick, 0, *self.q_d_raw, 0))
        self._out += encode_frame(self.tctrl.frame_id, self.tctrl.encode(*([0.0] * n), *([0.0] * n)))
        self._out += encode_frame(self.cmd.frame_id, self.cmd.encode(tick, 1, *self.duty_raw, *([1] * n), 0))

    def _read(self, timeout: float | None) -> bytes:
        out, self._out = bytes(self._out), bytearray()
        return out


def _run(tmp_path: Path, n: int, ticks: int,
         faults: tuple[str, ...] = ()) -> tuple[Any, StandInLink, ProtocolMonitor, FaultSet]:
    cat = catalogue_for_joints(n)
    link = StandInLink(cat)
    device, plant = _Device(n), _Plant(n)
    fs = FaultSet([parse_fault(f, n_joints=n) for f in faults], seed=3)
    fs.bind(device, plant, None)
    mon = ProtocolMonitor(cat, 1, 0, strict_ticks=True)
    rec = Recorder(tmp_path / "run.mcap", {"format": LOG_FORMAT, "tick_rate_hz": RATE, "controller": "PID"},
                   n_joints=n)
    try:
        done = run_lockstep(link=link, plant=plant, device=device, traj=_Traj(n), rec=rec, proc=None,
                            n_ticks=ticks, tick_rate_hz=RATE, period=1, latency=1, command_timeout=0.1,
                            faults=fs, monitor=mon)
    finally:
        rec.close()
    assert done == ticks
    return read_log(rec.path), link, mon, fs


@pytest.mark.parametrize("n", [1, 3, 7])
def test_the_loop_holds_every_joint_of_an_n_joint_device(tmp_path: Path, n: int) -> None:
    lg, link, mon, _ = _run(tmp_path, n, 1500)
    assert mon.count == 0, mon.describe()
    assert lg.n_joints == n and len(lg) == 1500
    tk = lg.ticks
    end = np.degrees(tk["q"][-1])
    assert np.allclose(end, [_target_deg(j) for j in range(n)], atol=0.3), end  # every joint at its target
    # each tick's duty is the stand-in's command for the tick the record says is in force
    k = np.flatnonzero(tk["cmd_tick"] >= 0)
    assert k[0] == 1  # latency 1: COMMAND(0) applies over tick 1
    want = np.array([link.commanded[int(c)] for c in tk["cmd_tick"][k]])
    assert np.array_equal(tk["duty"][k], want)
    assert np.all(tk["enable"][k] == 1) and np.all(tk["fw_state"][k] == 1)
    # the firmware's q_d reached the record in SI (rad), through the catalogue's TickField
    assert np.allclose(np.degrees(tk["q_d"][k]), [_target_deg(j) for j in range(n)], atol=0.01)
    # the pots sent are the ground truth through the stand-in pots, joint by joint
    assert np.array_equal(tk["adc"][:, :n], np.vectorize(_counts)(tk["q"]))


@pytest.mark.parametrize("n", [3, 7])
def test_a_fault_on_the_last_joint_acts_on_that_joint_alone(tmp_path: Path, n: int) -> None:
    """pot{N} open at 0.5 s: its counts go to 0, the stand-in reads the joint at -102 deg and
    drives it away; every other joint stays at its target."""
    lg, _, mon, fs = _run(tmp_path, n, 1500, (f"pot{n}:open@0.5s",))
    tk = lg.ticks
    after = tk["t"] >= 0.5
    assert fs.onset == [0.5]
    assert np.all(tk["adc"][after, n - 1] == 0) and np.all(tk["adc"][~after, n - 1] > 0)
    assert np.all(tk["adc"][after, :n - 1] > 0)  # the other pots are untouched
    end = np.degrees(tk["q"][-1])
    assert np.allclose(end[:n - 1], [_target_deg(j) for j in range(n - 1)], atol=0.3)
    assert end[n - 1] > _target_deg(n - 1) + 20.0  # the joint whose pot is open runs away
    assert mon.count == 0


def test_the_live_signals_are_the_devices(tmp_path: Path) -> None:
    """What a fault's `when` may name (when_signals) is what the loop supplies, for N joints."""
    n = 3
    cat = catalogue_for_joints(n)
    rec = Recorder(tmp_path / "run.mcap", {}, n_joints=n)
    path = TickPath(StandInLink(cat), device=_Device(n), plant=_Plant(n), traj=_Traj(n), rec=rec,
                    tick_rate_hz=RATE, period=1, estimator=None, faults=None, monitor=None, lockstep=True)
    rec.close()
    assert set(path.live()) == set(when_signals(n))


def test_a_recorder_catalogue_or_device_of_another_joint_count_is_refused(tmp_path: Path) -> None:
    def path(rec_n: int, cat_n: int, dev_n: int) -> None:
        rec = Recorder(tmp_path / "run.mcap", {}, n_joints=rec_n)
        try:
            TickPath(StandInLink(catalogue_for_joints(cat_n)), device=_Device(dev_n), plant=_Plant(dev_n),
                     traj=_Traj(dev_n), rec=rec, tick_rate_hz=RATE, period=1, estimator=None, faults=None,
                     monitor=None, lockstep=True)
        finally:
            rec.close()

    with pytest.raises(TickPathError, match=r"^the device has 3 joints, the recorder's tick record 2; "
                                            r"make the Recorder with n_joints=3$"):
        path(2, 3, 3)
    with pytest.raises(TickPathError, match=r"^the device has 3 joints, the catalogue's COMMAND 2 duties; "
                                            r"use the catalogue for 3 joints$"):
        path(3, 2, 3)


# -- the 3-joint firmware core (make -C firmware NJ=3) in the loop -------------------------------------
#: the firmware's default device model (firmware/core/fw.c set_defaults): pot 300 deg over 4096
#: counts about 2048, current sensor 66 mV/A on 3.3 V over 4096 counts, motor R 16 ohm, k_t 0.435
#: N.m/A and k_e 0.787 V s/rad at the output, inertia 2.3e-3 kg m^2
FW_DEG_PER_COUNT = 300.0 / 4096.0
FW_AMPS_PER_COUNT = (3.3 / 4096.0) / 0.066
FW_R, FW_KT, FW_KE, FW_J = 16.0, 0.435, 0.787, 2.3e-3


class _FwMotor:
    def __init__(self) -> None:
        self.current = 0.0

    def step(self, v: float, coast: bool, dq: float) -> float:
        self.current = 0.0 if coast else (v - FW_KE * dq) / FW_R
        return FW_KT * self.current


class _FwJoint:
    def __init__(self) -> None:
        self.motor, self.bridge = _FwMotor(), _Bridge()


class _FwDevice(_Device):
    """Joints the firmware's default model describes, sampled through its default sensors."""

    def __init__(self, n: int) -> None:
        self.joints = [_FwJoint() for _ in range(n)]  # type: ignore[misc]

    def sample(self, q: tuple[float, ...]) -> tuple[int, ...]:
        pots = tuple(max(0, min(4095, round(2048 + math.degrees(x) / FW_DEG_PER_COUNT))) for x in q)
        return pots + tuple(max(0, min(4095, round(2048 + j.motor.current / FW_AMPS_PER_COUNT)))
                            for j in self.joints)


class _FwPlant(_Plant):
    def __init__(self, q0_deg: list[float]) -> None:
        super().__init__(len(q0_deg))
        self.q = tuple(math.radians(x) for x in q0_deg)

    def step(self, tau: tuple[float, ...]) -> None:
        dq = tuple(w + DT * t / FW_J for w, t in zip(self.dq, tau, strict=True))
        self.q = tuple(x + DT * w for x, w in zip(self.q, dq, strict=True))
        self.dq = dq


def _run_core(tmp_path: Path, q0: list[float], ticks: int,
              faults: tuple[str, ...] = ()) -> tuple[np.ndarray, ProtocolMonitor, FaultSet]:
    """The n-joint core (libfwcore.so of make NJ=n) in the lockstep loop, PID holding q_d = 0."""
    from firmware_link.inproc import InprocLink
    from rig.conform.session import Session
    from tests.fwcore import build_nj

    n = len(q0)
    cat = catalogue_for_joints(n)
    link = InprocLink(build_nj(n) / "libfwcore.so", cat)
    ack = Session(link, cat).configure({}, waypoints=(), base=False, level=0)
    assert ack is not None and ack["result"] == 0, ack
    device, plant = _FwDevice(n), _FwPlant(q0)
    fs = FaultSet([parse_fault(f, n_joints=n) for f in faults], seed=5)
    fs.bind(device, plant, None)
    mon = ProtocolMonitor(cat, 1, 0, strict_ticks=True)
    rec = Recorder(tmp_path / "run.mcap", {"format": LOG_FORMAT, "tick_rate_hz": RATE, "controller": "PID"},
                   n_joints=n)
    try:
        run_lockstep(link=link, plant=plant, device=device, traj=_Traj(n), rec=rec, proc=None, n_ticks=ticks,
                     tick_rate_hz=RATE, period=1, latency=1, command_timeout=0.1, faults=fs, monitor=mon)
    finally:
        rec.close()
        link.close()
    return read_log(rec.path).ticks, mon, fs


@pytest.mark.firmware
def test_the_3_joint_firmware_core_holds_each_joint_it_is_sent(tmp_path: Path) -> None:
    """Each joint, started at its own angle, is brought back by its own duty; the record has the
    firmware's 3 duties, its s_j = q_j - q_d,j and no protocol violation."""
    q0 = [6.0, -9.0, 12.0]
    tk, mon, _ = _run_core(tmp_path, q0, 2000)
    assert mon.count == 0, mon.describe()
    assert len(tk) == 2000 and np.all(tk["fw_state"][1:] == 1) and np.all(tk["fw_faults"] == 0)
    q = np.degrees(tk["q"])
    assert np.all(np.abs(q[-1]) < 0.5), q[-1]  # every joint back at q_d = 0 from its own start
    # in the first 50 ms each duty pushes its own joint back: the sign opposite to that joint's start
    early = tk["duty"][2:50]
    assert np.all(np.sign(early.mean(axis=0)) == -np.sign(q0)), early.mean(axis=0)
    # TELEM_CTRL's s_j is the PID's error q_j - q_d,j of the angle SENSOR(k) carried, joint by joint
    # (q_d = 0): within half a pot count (0.037 deg) and s's wire resolution
    k = np.arange(10, 2000)
    assert np.allclose(np.degrees(tk["s"][k]), q[k], atol=0.045)


@pytest.mark.firmware
def test_pot3_open_on_the_3_joint_firmware_is_its_sr1(tmp_path: Path) -> None:
    """pot3:open (a target the orthosis does not have) reaches the 3-joint core as joint 3's
    counts at 0: SR-1 makes it safe with its POT3 bit, within the debounce's 3 samples; the
    scenario language judges it on the 3-joint record."""
    from firmware_link.devicecat import fault_names

    tk, mon, fs = _run_core(tmp_path, [2.0, -2.0, 3.0], 600, ("pot3:open@0.3s",))
    assert fs.onset == [0.3] and mon.count == 0
    pot3 = 1 << fault_names(3).index("POT3")
    safe = np.flatnonzero(tk["fw_state"] == 2)
    assert len(safe) and np.all(tk["fw_faults"][safe] == pot3)
    assert np.all(tk["enable"][safe] == 0) and np.all(tk["duty"][safe] == 0)
    c = parse_criterion({"name": "SR-1 on joint 3", "after": "fault 0", "expect": "fw_state == SAFE",
                         "within": "5ms"}, 0, 1, 3)
    got = c.evaluate(tk, fs.onset, len(tk) / RATE)
    assert got["passed"] and 2.0 <= got["value"] <= 5.0, got  # 3 samples, applied a tick later
