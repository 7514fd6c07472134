"""Every fault kind reaches the layer it claims (rig/faults.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rig import Run, load_scenario, read_log
from rig.conditions import parse_condition
from rig.faults import KINDS, FaultError, FaultSet, parse_fault
from rig.scenario import DEFAULT_SCENARIO
from sim import PatientForce, Plant
from sim.fixtures import Waveform
from virtual_device import VirtualDevice, load_profile
from virtual_device.motor import MotorParams

PROFILE = load_profile()
SAFE = 2
F_LINK_SILENCE, F_BAD_FRAMES, F_POT1, F_DIAG1 = 1, 2, 4, 64


# -- the vocabulary -------------------------------------------------------------------

def test_parse_fault_forms() -> None:
    f = parse_fault("pot1:offset=40@2s-3.5s~100ms/200ms")
    assert (f.target, f.kind, f.value, f.layer) == ("pot1", "offset", 40.0, "signal")
    s = f.schedule
    assert (s.start, s.stop, s.on, s.off) == (2.0, 3.5, 0.1, 0.2)
    assert s.active(2.05, None) and not s.active(2.15, None) and s.active(2.31, None)
    assert not s.active(3.6, None) and not s.active(1.9, None)
    assert parse_fault("link:drop").value == 1.0  # defaults
    assert parse_fault("firmware:stall@250ms").schedule.start == 0.25


@pytest.mark.parametrize(("spec", "match"), [
    ("pot3:open", "unknown target 'pot3'"),
    ("pot1:melt", "pot1 has no fault 'melt'"),
    ("pot1:offset", "offset needs a value"),
    ("link:drop=1.5", "within 0.0..1.0"),
    ("pot1:open=3", "open takes no value"),
    ("pot1:open@5x", "expected a time like 5s"),
    ("pot1:open@5s-4s", "stop 4 s is not after start 5 s"),
    ("pot1 open", "expected TARGET:KIND"),
])
def test_bad_fault_specs(spec: str, match: str) -> None:
    with pytest.raises(FaultError, match=match):
        parse_fault(spec)


def test_every_kind_has_a_target() -> None:
    from rig.faults import TARGETS

    layers = {layer for layer, _ in TARGETS.values()}
    # the dead-man's is a target of a device with the button only (tests/test_exo_loop.py)
    assert layers | {"deadman"} == set(KINDS)
    assert parse_fault("deadman:release@1s").layer == "deadman"


# -- signal layer: what the firmware receives ----------------------------------------

@pytest.mark.parametrize(("spec", "check"), [
    ("pot1:open", lambda v, t: v == 0),
    ("pot1:short_gnd", lambda v, t: v == 0),
    ("pot1:short_supply", lambda v, t: v == 4095),
    ("pot1:stuck", lambda v, t: v == 2100),             # the value at the onset
    ("pot1:offset=-50", lambda v, t: v == 2200 - 50),
    ("pot1:gain=2", lambda v, t: v == 2048 + 2 * (2200 - 2048)),
    ("pot1:drift=100", lambda v, t: v == 2200 + round(100 * (t - 1.0))),
    ("pot1:lost_resolution=4", lambda v, t: v == (2200 >> 4) << 4),
])
def test_signal_faults_reach_the_adc_counts(spec: str, check) -> None:  # type: ignore[no-untyped-def]
    fs = FaultSet([parse_fault(spec + "@1s")], seed=0)
    fs.begin_tick(999, 0.999, None)
    assert fs.adc(999, 0.999, (2100, 2000, 2048, 2048)) == (2100, 2000, 2048, 2048)  # not yet
    for k in range(1000, 1300):
        fs.begin_tick(k, k / 1000, None)
        first = 2100 if k == 1000 else 2200
        out = fs.adc(k, k / 1000, (first, 2000, 2048, 2048))
        assert out[1:] == (2000, 2048, 2048)  # the other channels untouched
        if k > 1000:
            assert check(out[0], k / 1000), (spec, k, out[0])


def test_noise_and_intermittent_are_seeded() -> None:
    def run(spec: str, seed: int) -> list[int]:
        fs = FaultSet([parse_fault(spec)], seed=seed)
        out = []
        for k in range(500):
            fs.begin_tick(k, k / 1000, None)
            out.append(fs.adc(k, k / 1000, (2048, 2048, 2048, 2048))[2])
        return out

    a, b, c = run("cur1:noise=5", 1), run("cur1:noise=5", 1), run("cur1:noise=5", 2)
    assert a == b and a != c and 3 < np.std(a) < 7
    drops = run("cur1:intermittent=0.3", 1)
    assert 0.2 < drops.count(0) / len(drops) < 0.4 and set(drops) == {0, 2048}


def test_open_potentiometer_makes_the_firmware_receive_the_rail_count(
        asan_firmware: Path, tmp_path: Path) -> None:
    sc = load_scenario(DEFAULT_SCENARIO)
    sc.duration = 2.5
    res = Run(sc, tmp_path, firmware=asan_firmware, faults=[parse_fault("pot1:open@1.5s")]).execute()
    t = read_log(res.log).ticks
    assert np.all(t["adc"][1500:, 0] == 0) and np.all(t["adc"][:1500, 0] > 2000)
    assert t["fw_state"][1503] == SAFE and t["fw_faults"][1503] & F_POT1
    assert res.faults[0]["onset_s"] == pytest.approx(1.5)


# -- actuator layer -------------------------------------------------------------------

def test_actuator_faults_reach_the_device() -> None:
    dev = VirtualDevice(PROFILE, 1e-3, 0)
    plant = Plant(PROFILE, 1e-3)
    faults = [parse_fault(s) for s in ("bridge1:fault@0s", "motor2:open@0s")]
    fs = FaultSet(faults, 0)
    fs.bind(dev, plant, None)
    fs.begin_tick(0, 0.0, None)
    assert dev.status_bits() == 1  # DIAG of bridge 1 in SENSOR.status
    assert dev.actuate((0.5, 0.5), (True, True), (0.0, 0.0)) == (0.0, 0.0)
    assert dev.joints[1].motor.current == 0.0  # open winding: no current although driven
    dev2 = VirtualDevice(PROFILE, 1e-3, 0)
    fs2 = FaultSet([parse_fault("motor1:torque_loss=0.5"), parse_fault("supply:sag=6")], 0)
    fs2.bind(dev2, plant, None)
    fs2.begin_tick(0, 0.0, None)
    assert dev2.joints[0].bridge.output(1.0, True) == (6.0, True)
    for _ in range(5):
        tau = dev2.actuate((1.0, 0.0), (True, True), (0.0, 0.0))
    m = MotorParams.from_profile(PROFILE)
    assert tau[0] == pytest.approx(0.5 * m.ratio * m.kt * 6.0 / m.resistance, rel=1e-6)  # into the gear
    plant.close()


def test_bridge_fault_reaches_the_firmware(asan_firmware: Path, tmp_path: Path) -> None:
    sc = load_scenario(DEFAULT_SCENARIO)
    sc.duration = 2.0
    res = Run(sc, tmp_path, firmware=asan_firmware, faults=[parse_fault("bridge1:fault@1s")]).execute()
    t = read_log(res.log).ticks
    assert np.all(t["diag"][1000:] == 1) and np.all(t["voltage"][1000:, 0] == 0.0)
    assert t["fw_state"][1001] == SAFE and t["fw_faults"][1001] & F_DIAG1


# -- mechanics layer ------------------------------------------------------------------

def _mech(spec: str) -> tuple[Plant, FaultSet]:
    plant = Plant(PROFILE, 1e-3)
    fs = FaultSet([parse_fault(spec)], 0)
    fs.bind(VirtualDevice(PROFILE, 1e-3, 0), plant, None)
    fs.begin_tick(0, 0.0, None)
    return plant, fs


def test_friction_fault_scales_the_gearbox_friction() -> None:
    plant, _ = _mech("joint2:friction=3")
    coulomb = MotorParams.from_profile(PROFILE).coulomb_out
    for _ in range(200):
        plant.step((0.0, 2.5 * coulomb))  # held: 2.5x is below 3x friction
    assert abs(plant.q[1]) < 1e-6 and plant.tau_friction[1] == pytest.approx(-2.5 * coulomb, rel=1e-3)
    plant.close()


def test_locked_joint_does_not_move() -> None:
    plant, _ = _mech("joint1:locked")
    for _ in range(300):
        plant.step((0.29, 0.0))
    assert abs(plant.q[0]) < 1e-4
    plant.close()


def test_backlash_transmits_nothing_inside_the_gap() -> None:
    plant, _ = _mech("joint2:backlash=2")
    plant.step((0.05, 0.0))  # take up the slack on the + flank
    for _ in range(50):
        plant.step((0.0, 0.05))
    assert plant._tau_motor[1] == 0.05  # on the flank: the torque passes
    plant.step((0.0, -0.05))  # reversal: the gear crosses the 2 deg gap first
    assert plant._tau_motor[1] == 0.0
    crossed = 0
    for k in range(100):
        plant.step((0.0, -0.05))
        if plant._tau_motor[1] != 0.0:
            crossed = k + 1
            break
    # crossing 2 deg at 0.05 N.m on the reflected rotor inertia: sqrt(2 gap J / tau) ~ 7 ms
    gap, j_g = math.radians(2.0), MotorParams.from_profile(PROFILE).reflected_inertia
    assert crossed == pytest.approx(1e3 * math.sqrt(2 * gap * j_g / 0.05), abs=3)
    plant.close()


# -- link layer -----------------------------------------------------------------------

def _link(spec: str, k0: int = 0, n: int = 20, lockstep: bool = True) -> list[tuple[bytes, int | None, bool]]:
    fs = FaultSet([parse_fault(spec)], 0)
    fs.clock_frame = lambda k, reason: b"C%d:%03d\x00" % (reason, k)
    fs.lockstep = lockstep
    out = []
    for k in range(k0, k0 + n):
        fs.begin_tick(k, k / 1000, None)
        out.append(fs.link(k, b"S%03d\x00" % k))
    return out


def test_link_faults_shape_what_goes_on_the_wire() -> None:
    assert all(f == (b"C1:%03d\x00" % k, k, False) for k, f in enumerate(_link("link:burst")))
    # a cut link: in lockstep only the board's timer (CLOCK LINK_DOWN) reaches the firmware, and
    # its answers are still owed; in real time nothing goes out, and CLOCK(RESYNC) leads when it is back
    assert all(f == (b"C2:%03d\x00" % k, k, False) for k, f in enumerate(_link("link:disconnect")))
    rt = _link("link:disconnect@2ms-5ms", lockstep=False, n=8)
    assert [f[0] for f in rt[2:5]] == [b"", b"", b""] and all(f[1] is None for f in rt[2:5])
    assert rt[5] == (b"C3:005\x00S005\x00", 5, True) and rt[6] == (b"S006\x00", 6, True)
    assert _link("link:disconnect@2ms-5ms", n=8)[5] == (b"S005\x00", 5, True)  # lockstep: no resync needed
    assert all(f[1] is None and f[0] != b"S%03d\x00" % k for k, f in enumerate(_link("link:corrupt=1")))
    delayed = _link("link:delay=3")
    assert [f[1] for f in delayed[:3]] == [None, None, None]
    assert all(delayed[k][0] == b"S%03d\x00" % (k - 3) and delayed[k][1] == k - 3 for k in range(3, 20))
    jit = [f[1] for f in _link("link:jitter=4", n=200) if f[1] is not None]
    assert jit == sorted(jit) and len(set(jit)) > 100  # delivered in order, with varying delay
    assert all(f[0] == (b"S%03d\x00" % k) * 2 for k, f in enumerate(_link("link:duplicate=1")))
    re = _link("link:reorder=1", n=2)
    assert re[0] == (b"", None, True) and re[1][0] == b"S001\x00S000\x00"  # the older frame arrives late
    bab = _link("link:babble=3", n=1)[0][0]
    assert bab.endswith(b"S000\x00") and bab.count(b"\x00") == 4


@pytest.mark.parametrize(("spec", "check"), [
    # delay: the commands that drive the plant answer ticks 5 older
    ("link:delay=5@1s-2s", lambda t, r: np.all(t["cmd_tick"][1010:1990] == np.arange(1009, 1989) - 5)),
    # jitter: each frame 0..4 ticks late, never out of order
    ("link:jitter=4@1s-2s", lambda t, r: np.all(np.diff(t["cmd_tick"][1010:1990]) >= 0)
     and np.all((np.arange(1009, 1989) - t["cmd_tick"][1010:1990]) <= 5)
     and len(set((np.arange(1009, 1989) - t["cmd_tick"][1010:1990]).tolist())) > 2),
    # duplicates are recognised: one answer per tick, nothing late, nothing bad
    ("link:duplicate=1@1s-2s", lambda t, r: r.link["late"] == 0 and t["fw_bad_frames"][-1] == 0
     and np.all(t["cmd_tick"][1001:2000] == np.arange(1000, 1999))),
    # corrupted frames are counted by the firmware and not answered
    ("link:corrupt=0.2@1s-2s", lambda t, r: 150 < t["fw_bad_frames"][-1] < 250),
    # babble: one garbage frame a tick, counted, never ten in a row
    ("link:babble=1@1s-1.5s", lambda t, r: t["fw_bad_frames"][-1] == 500 and np.all(t["fw_state"][2:] == 1)),
    # reordered frames: the late one is stale for the firmware, the loop goes on
    ("link:reorder=0.05@1s-2s", lambda t, r: np.all(t["fw_state"][2:] == 1) and r.error is None),
    # a drop replaces SENSOR by CLOCK: the firmware's clock runs on without data
    ("link:drop=1@1s-1.03s", lambda t, r: np.all(t["sensor_sent"][1000:1030] == 0)
     and np.all(t["fw_state"][2:] == 1)),
    # disconnect longer than the 50 ms timeout: silence reported when the link is back
    ("link:disconnect@1s-1.2s", lambda t, r: t["fw_state"][1201] == SAFE
     and t["fw_faults"][1201] & F_LINK_SILENCE and t["fw_state"][-1] == 1),
])
def test_link_faults_reach_the_firmware(asan_firmware: Path, tmp_path: Path, spec: str,
                                        check) -> None:  # type: ignore[no-untyped-def]
    sc = load_scenario(DEFAULT_SCENARIO)
    sc.duration = 2.5
    res = Run(sc, tmp_path, firmware=asan_firmware, faults=[parse_fault(spec)]).execute()
    assert res.error is None, res.error
    assert check(read_log(res.log).ticks, res)


# -- firmware layer, conditions, fixtures ---------------------------------------------

def test_firmware_stall_is_detected_and_leaves_a_complete_log(asan_firmware: Path, tmp_path: Path) -> None:
    sc = load_scenario(DEFAULT_SCENARIO)
    sc.duration = 3.0
    sc.firmware.command_timeout_s = 0.2
    run = Run(sc, tmp_path, firmware=asan_firmware, faults=[parse_fault("firmware:stall@1s"),
                                                            parse_fault("pot2:noise=3")])
    res = run.execute()
    assert res.error is not None and "stopped answering" in res.error
    lg = read_log(res.log)
    assert lg.complete and 1000 <= len(lg) <= 1005
    assert lg.meta["faults"] == ["firmware:stall@1s", "pot2:noise=3"]


def test_a_fault_can_start_when_a_condition_holds(asan_firmware: Path, tmp_path: Path) -> None:
    sc = load_scenario(DEFAULT_SCENARIO)
    sc.duration = 3.0
    f = parse_fault("bridge1:fault", when=parse_condition("|q1| > 10deg"))
    res = Run(sc, tmp_path, firmware=asan_firmware, faults=[f]).execute()
    t = read_log(res.log).ticks
    k = int(np.flatnonzero(t["diag"] == 1)[0])
    assert np.degrees(abs(t["q"][k, 0])) > 10 >= np.degrees(abs(t["q"][k - 1, 0]))


@pytest.mark.parametrize("cond", ["|e1| > 2deg", "t >= 1s", "fw_faults != 0", "enable1 == 0"])
def test_a_when_condition_on_a_signal_the_loop_never_supplies_is_refused(cond: str) -> None:
    """Such a fault would never trigger and the run would fail only as 'never became active'."""
    sig = parse_condition(cond).signal
    with pytest.raises(FaultError) as exc:
        parse_fault("bridge1:fault", when=parse_condition(cond))
    msg = str(exc.value)
    assert "\n" not in msg and f"{sig!r}" in msg and "q1" in msg and "fw_state" in msg, msg
    assert msg.startswith("fault 'bridge1:fault': when"), msg


def test_a_scenario_when_on_an_unsupplied_signal_names_the_field(tmp_path: Path) -> None:
    from rig.scenario import ScenarioError

    p = tmp_path / "s.toml"
    p.write_text('[scenario]\nduration = 1.0\n[[faults]]\nspec = "pot1:open"\nwhen = "|e1| > 2deg"\n')
    with pytest.raises(ScenarioError, match=r"faults\[0\]: fault 'pot1:open': when .*'e1'.* q1, q2"):
        load_scenario(p)


def test_the_when_signals_are_those_the_lockstep_loop_supplies(asan_firmware: Path, tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """WHEN_SIGNALS (what parse_fault accepts) and the loop's live signals cannot drift apart."""
    from rig.faults import WHEN_SIGNALS

    seen: list[set[str]] = []
    real = FaultSet.begin_tick

    def spy(self: FaultSet, k: int, t: float, live) -> None:  # type: ignore[no-untyped-def]
        if live is not None and not seen:
            seen.append(set(live()))
        real(self, k, t, live)

    monkeypatch.setattr(FaultSet, "begin_tick", spy)
    sc = load_scenario(DEFAULT_SCENARIO)
    sc.duration = 0.05
    Run(sc, tmp_path, firmware=asan_firmware,
        faults=[parse_fault("bridge1:fault", when=parse_condition("|q1| > 80deg"))]).execute()
    assert seen and seen[0] == set(WHEN_SIGNALS)


def test_a_when_fault_is_refused_in_real_time(tmp_path: Path) -> None:
    """The real-time loop supplies no live signals, so a `when` fault would never trigger there."""
    from rig.scenario import ScenarioError

    sc = load_scenario(DEFAULT_SCENARIO)
    sc.duration = 0.1
    f = parse_fault("bridge1:fault", when=parse_condition("|q1| > 10deg"))
    with pytest.raises(ScenarioError, match=r"^fault 0 `bridge1:fault`: when `\|q1\| > 10deg` .*real time"):
        Run(sc, tmp_path, faults=[f], mode="realtime")
    sc.faults = [f]
    with pytest.raises(ScenarioError, match="real time"):
        Run(sc, tmp_path, mode="realtime")


@pytest.mark.parametrize("profile", ["step", "ramp", "push", "hold_release", "tremor", "spasm", "ou"])
def test_patient_force_profiles(profile: str) -> None:
    f = PatientForce(Waveform(profile, start=1.0, duration=2.0, rise=0.5, hold=1.0, fall=0.2), 2.0,
                     (0.0, 1.0, 0.0), (0.0, 0.0, 0.06), seed=4)
    t = np.arange(0.0, 4.0, 1e-3)
    fy = np.array([f.force((0.0, 0.0, 0.0), x)[1] for x in t])
    assert np.all(fy[t < 1.0] == 0.0)
    assert np.abs(fy).max() <= 2.0 * (4.0 if profile == "ou" else 1.0) + 1e-9
    assert np.abs(fy[(t > 1.0) & (t < 3.0)]).max() > 0.5
    if profile == "ou":  # seeded
        g = PatientForce(Waveform(profile, start=1.0, duration=2.0), 2.0, (0.0, 1.0, 0.0), (0.0, 0.0, 0.06),
                         seed=4)
        assert [g.force((0, 0, 0), x)[1] for x in t[:1500]] == list(fy[:1500])


def test_killing_the_firmware_under_a_fault(asan_firmware: Path, tmp_path: Path) -> None:
    from tests.conftest import firmware_processes

    sc = load_scenario(DEFAULT_SCENARIO)
    sc.duration = 3.0
    run = Run(sc, tmp_path, firmware=asan_firmware, faults=[parse_fault("link:jitter=3@0.5s")],
              firmware_actions=[(1.2, lambda p: p.proc.kill())])
    res = run.execute()
    assert res.error is not None and "SIGKILL" in res.error
    lg = read_log(res.log)
    assert lg.complete and lg.events[-1]["reason"] == "firmware_exited" and len(lg) >= 1195
    assert run.proc is not None and run.proc.pid not in {p for p, _ in firmware_processes()}
