"""The joints under test (issue 15 §4): the scenario's ``controller.joints`` runs its controller on
those joints and a position hold (the PID on the reference, with each joint's KPj/KIj/KDj) on the
others, as in [FSMC-exo]'s experiment. The mask travels as PARAM CONTROLLER_JOINTS
(docs/protocol.md "Joints under test"), sent only when a joint is held."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from firmware_link.devicecat import DeviceSpec, param_ids
from firmware_link.framing import encode_frame
from rig import Run, load_scenario
from rig.errors import ScenarioError
from rig.handshake import config_refusal
from rig.recorder import read_log
from tests.fwcore import DeviceCore

EXO = DeviceSpec(7, ("torque",) * 7, ft_sensor=True, deadman=True)
MID = 2048
BAD_PARAM_VALUE = 5
CONTROLLER_JOINTS_ID = 150
#: the PID's gains, a different set per joint so that a joint's torque names the gains it used
PID = {**{f"KP{j}": 2.0 + 0.5 * j for j in range(1, 8)}, **{f"KI{j}": 1.0 + j for j in range(1, 8)},
       **{f"KD{j}": 0.01 * j for j in range(1, 8)}}
#: the fuzzy SMC's surface on every joint (the default MODEL_Mj 2.3 g.m^2) and a torque range the
#: telemetry's tau (+-0.327 N.m) carries
FSMC = {**{f"FSMC_EPS_HAT{j}": 5.0 for j in range(1, 8)}, "TAU_MAX": 0.3,
        **{f"TQ{j}_MAX_NM": 0.3 for j in range(1, 8)}}


def _pots(tick: int) -> list[int]:
    """Every joint off its plan (0 deg: no waypoints), by an amount that grows with the tick, so
    that the error, its rate and its integral all reach the torque."""
    return [MID + (j + 1) * (3 + tick) * (-1) ** j for j in range(7)]


def _drive(core: DeviceCore, ticks: int = 30) -> list[dict[str, dict[str, float]]]:
    """SENSOR frames for ``ticks`` ticks; each tick's answer, message name -> values."""
    codec = core.cat["SENSOR"]
    out = []
    for tick in range(ticks):
        values = [tick, 0, *_pots(tick), *[MID] * 6, 1]
        core.fw.sent.clear()
        core.fw.feed(encode_frame(codec.frame_id, codec.encode(*values)))
        out.append({core.cat.by_id[i].name: core.cat.decode_physical(i, p) for i, p in core.fw.sent})
    return out


def _run(controller: str, params: dict[str, float]) -> list[dict[str, dict[str, float]]]:
    core = DeviceCore(EXO, telemetry_level=1)
    ack = core.configure(params, controller)
    assert ack["result"] == 0, ack
    return _drive(core)


@pytest.fixture(scope="module")
def exo_runs() -> dict[str, list[dict[str, dict[str, float]]]]:
    """The same 30 ticks under the PID on every joint, the fuzzy SMC on every joint, and the fuzzy
    SMC on joint 3 with the others held."""
    return {"pid": _run("PID", {**PID, **FSMC}), "fsmc": _run("FSMC", {**PID, **FSMC}),
            "held": _run("FSMC", {**PID, **FSMC, "CONTROLLER_JOINTS": 4.0})}


@pytest.mark.firmware
def test_a_held_joints_torque_is_the_pids_and_the_joint_under_tests_the_fuzzy_smcs(exo_runs) -> None:  # type: ignore[no-untyped-def]
    pid, fsmc, held = exo_runs["pid"], exo_runs["fsmc"], exo_runs["held"]
    for k, (p, f, h) in enumerate(zip(pid, fsmc, held, strict=True)):
        assert h["COMMAND"]["state"] == 1 and h["COMMAND"]["faults"] == 0
        for j in range(1, 8):
            want = f if j == 3 else p
            for sig in (f"tau{j}", f"s{j}"):
                assert h["TELEM_CTRL"][sig] == want["TELEM_CTRL"][sig], (k, sig)
            assert h["COMMAND"][f"dac{j}"] == want["COMMAND"][f"dac{j}"], (k, j)
            # the gains telemetry: the fuzzy SMC's epsilon on joint 3 only
            assert h["TELEM_GAIN"][f"k_a{j}"] == (f["TELEM_GAIN"]["k_a3"] if j == 3 else 0.0)
        assert h["TELEM_IMP"]["held"] == 0b1111011 and f["TELEM_IMP"]["held"] == 0
    # the two controllers differ on every joint, so the comparison above could fail
    last_p, last_f = pid[-1]["TELEM_CTRL"], fsmc[-1]["TELEM_CTRL"]
    assert all(last_p[f"tau{j}"] != last_f[f"tau{j}"] for j in range(1, 8))
    assert fsmc[-1]["TELEM_GAIN"]["k_a3"] >= 5.0


@pytest.mark.firmware
def test_a_held_joint_uses_its_own_pid_gains(exo_runs) -> None:  # type: ignore[no-untyped-def]
    """The first tick by hand: no speed yet (the filtered finite difference starts at 0), so
    tau_j = -(KPj delta_j + KIj delta_j dt) with delta_j = q_j - 0."""
    from firmware_link.catalogue import catalogue_for
    from virtual_device import device_spec, load_profile

    ctrl = catalogue_for(DeviceSpec(*device_spec(load_profile("upper_limb_exoskeleton"))))["TELEM_CTRL"]
    first = exo_runs["held"][0]["TELEM_CTRL"]
    for j in (1, 2, 4, 5, 6, 7):
        delta = math.radians((_pots(0)[j - 1] - MID) * 300.0 / 4096)
        tau = -(PID[f"KP{j}"] * delta + PID[f"KI{j}"] * delta * 1e-3)
        # as TELEM_CTRL carries it: a torque joint's tau in 5 mN.m steps
        assert first[f"tau{j}"] == pytest.approx(ctrl.scale(f"tau{j}", ctrl.raw(f"tau{j}", tau)), abs=1e-9), j


@pytest.mark.firmware
def test_every_joint_under_test_is_the_default_byte_for_byte() -> None:
    """The orthosis: no CONTROLLER_JOINTS, or CONTROLLER_JOINTS = 3 (both joints), answers every
    frame as before the parameter existed, under each controller that may take a mask."""
    spec = DeviceSpec(2)
    for controller in ("PID", "SMC", "FSMC"):
        sent = []
        for extra in ({}, {"CONTROLLER_JOINTS": 3.0}):
            core = DeviceCore(spec, telemetry_level=1)
            assert core.configure({"KP1": 3.0, "KD2": 0.1, **extra}, controller)["result"] == 0
            codec = core.cat["SENSOR"]
            frames = []
            for tick in range(40):
                core.fw.sent.clear()
                core.fw.feed(encode_frame(codec.frame_id, codec.encode(
                    tick, 0, MID + 5 * tick, MID - 3 * tick, MID + 7, MID - 2)))
                frames += core.fw.sent
            sent.append(frames)
        assert sent[0] == sent[1], controller
        imp = [core.cat.decode_physical(i, p) for i, p in sent[0] if core.cat.by_id[i].name == "TELEM_IMP"]
        assert imp and all(m["held"] == 0 for m in imp)


@pytest.mark.firmware
@pytest.mark.parametrize("value", [0.0, 8.0, 1.5, -1.0, math.nan])
def test_a_mask_outside_the_joints_is_refused_and_named(value: float) -> None:
    core = DeviceCore(DeviceSpec(2))
    core.send("HELLO", {"protocol_version": 2, "tick_rate_hz": 1000, "pacing": 0})
    codec = core.cat["PARAM"]
    core.fw.feed(encode_frame(codec.frame_id, codec.encode(CONTROLLER_JOINTS_ID, value)))
    ((_, ack),) = core.send("CONFIG", {"controller": 3, "control_period_ticks": 1, "link_timeout_ms": 50,
                                       "bad_frame_limit": 10, "n_waypoints": 0, "n_params": 1, "start": 1,
                                       "telemetry_level": 0})
    assert (ack["result"], ack["bad_param_id"]) == (BAD_PARAM_VALUE, CONTROLLER_JOINTS_ID)


@pytest.mark.firmware
def test_the_asmc_with_a_held_joint_is_refused_and_named() -> None:
    core = DeviceCore(DeviceSpec(2))
    ack = core.configure({"CONTROLLER_JOINTS": 1.0}, "ASMC")
    assert (ack["result"], ack["bad_param_id"]) == (BAD_PARAM_VALUE, CONTROLLER_JOINTS_ID)
    assert core.configure({"CONTROLLER_JOINTS": 3.0}, "ASMC")["result"] == 0  # every joint: fine
    assert core.configure({"CONTROLLER_JOINTS": 1.0}, "FSMC")["result"] == 0


def test_the_refusal_of_the_mask_says_what_it_is_and_what_to_do() -> None:
    """What the rig says when a firmware refuses CONTROLLER_JOINTS: one older than the parameter
    refuses an unknown id so (docs/protocol.md), and the ASMC refuses a held joint."""
    from firmware_link.catalogue import catalogue_for_joints

    cat = catalogue_for_joints(7)
    text = config_refusal(cat, {"result": BAD_PARAM_VALUE, "bad_param_id": CONTROLLER_JOINTS_ID,
                                "bad_waypoint": 0xFF, "params_received": 40}, {"CONTROLLER_JOINTS": 4.0}, [])
    assert "CONTROLLER_JOINTS) = 4, the joints under test" in text and "rebuild it" in text
    assert "\n" not in text


def test_the_id_is_a_global_one_below_the_joint_stride_on_every_device() -> None:
    for spec in (DeviceSpec(1), DeviceSpec(2), EXO):
        ids = dict(param_ids(spec))
        assert ids["CONTROLLER_JOINTS"] == CONTROLLER_JOINTS_ID
        assert list(ids.values()).count(CONTROLLER_JOINTS_ID) == 1


# -- the scenario ------------------------------------------------------------------------------

EXO_SCENARIO = """
[scenario]
name = "held"
profile = "upper_limb_exoskeleton"
duration = 0.5

[controller]
name = "{controller}"
{lines}

[initial]
q_deg = [0.0, 15.0, 0.0, 90.0, 0.0, 0.0, 0.0]

[therapy]
waypoints = [[0.0, 0.0, 15.0, 0.0, 90.0, 0.0, 0.0, 0.0]]
"""


def _scenario(tmp_path: Path, lines: str, controller: str = "FSMC"):  # type: ignore[no-untyped-def]
    p = tmp_path / "held.toml"
    p.write_text(EXO_SCENARIO.format(controller=controller, lines=lines))
    return load_scenario(p)


@pytest.mark.parametrize(("lines", "match"), [
    ("joints = []", r"controller\.joints: expected a non-empty list of joint numbers, got \[\]; list the "
                    r"joints under test by number, 1 to 7 \(\[FSMC-exo\] upper-limb exoskeleton\), "
                    r"e\.g\. joints = \[3\]"),
    ("joints = 3", r"controller\.joints: expected a non-empty list of joint numbers, got 3; list"),
    ("joints = [8]", r"controller\.joints\[0\]: joint 8 is outside 1\.\.7; list the joints under test"),
    ("joints = [0]", r"controller\.joints\[0\]: joint 0 is outside 1\.\.7"),
    ("joints = [3, 3]", r"controller\.joints\[1\]: joint 3 is listed twice; list each joint under test once"),
    ("joints = [3.0]", r"controller\.joints\[0\]: expected a joint number, got 3\.0"),
    ("joints = [true]", r"controller\.joints\[0\]: expected a joint number, got True"),
    ('hold_preset = "fsmc_exo"', r"controller\.hold_preset: no joint is held; name the joints under test"),
    ('joints = [3]\nhold_preset = "nope"', r"controller\.hold_preset: expected one of 'tuned', 'paper', "
                                           r"'fsmc_exo', got 'nope'"),
    ("params = { CONTROLLER_JOINTS = 4 }",
     r"controller\.params\.CONTROLLER_JOINTS: set by controller\.joints; "
     r"write the joints under test as joints = \[3\] in \[controller\]"),
])
def test_a_bad_joints_list_is_refused_in_one_line_naming_the_field(tmp_path: Path, lines: str,
                                                                  match: str) -> None:
    with pytest.raises(ScenarioError, match=match) as err:
        _scenario(tmp_path, lines)
    assert "\n" not in str(err.value)


def test_the_asmc_with_joints_under_test_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError, match=r"controller\.joints: the ASMC couples the joints .* drop "
                                            r"controller\.joints, or use PID, SMC or FSMC"):
        _scenario(tmp_path, "joints = [3]", "ASMC")
    assert _scenario(tmp_path, "joints = [1, 2, 3, 4, 5, 6, 7]", "ASMC").controller.joints is not None
    # a controller named after loading (rig reproduce, hil.run): refused before the handshake
    ctl = _scenario(tmp_path, "joints = [3]").controller
    ctl.name = "ASMC"
    with pytest.raises(ScenarioError, match=r"^controller\.joints: the ASMC couples the joints"):
        ctl.firmware_params(7)


def test_the_mask_is_sent_only_when_a_joint_is_held(tmp_path: Path) -> None:
    ctl = _scenario(tmp_path, "joints = [3, 1]").controller
    assert ctl.firmware_params(7)["CONTROLLER_JOINTS"] == 5.0 and ctl.held_joints(7) == [2, 4, 5, 6, 7]
    for lines in ("", "joints = [7, 6, 5, 4, 3, 2, 1]"):
        ctl = _scenario(tmp_path, lines).controller
        assert "CONTROLLER_JOINTS" not in ctl.firmware_params(7) and ctl.held_joints(7) == []
    # the orthosis's shipped scenarios: none names joints, none sends the parameter
    for name in ("lateral_bending", "fsmc_exo_sinusoid", "patient_push_fast"):
        assert "CONTROLLER_JOINTS" not in load_scenario(name).controller.firmware_params(2)


def test_hold_preset_gives_the_held_joints_its_pid_gains(tmp_path: Path) -> None:
    ctl = _scenario(tmp_path, 'joints = [3]\nhold_preset = "fsmc_exo"\nparams = { KD5 = 0.1 }').controller
    p = ctl.firmware_params(7)
    assert [p[f"KP{j}"] for j in (1, 2, 4, 5, 6, 7)] == [8.5] * 6
    assert [p[f"KD{j}"] for j in (1, 2, 4, 5, 6, 7)] == [1.2, 1.2, 1.2, 0.1, 1.2, 1.2]  # params win
    assert "KP3" not in p  # the joint under test runs the fuzzy SMC: no PID gain of its own is sent


def test_the_exo_fsmc_scenario_holds_six_joints_and_the_log_shows_which(tmp_path: Path) -> None:
    """Half a second of the shipped fuzzy SMC scenario, in process: the log's metadata names the
    joints under test and the held ones, and its k_a (the fuzzy SMC's epsilon, TELEM_GAIN) is
    nonzero on shoulder rotation only."""
    sc = load_scenario("exo_shoulder_rotation_fsmc")
    assert sc.controller.joints == (3,) and sc.controller.hold_preset == "fsmc_exo"
    sc.duration = 0.5
    res = Run(sc, tmp_path / "run", firmware="inproc").execute()
    assert res.error is None, res.error
    lg = read_log(res.log)
    assert lg.meta["controller_joints"] == [3] and lg.meta["held_joints"] == [1, 2, 4, 5, 6, 7]
    k_a = lg["k_a"][100:]
    assert (k_a[:, 2] >= 3.0).all() and (np.delete(k_a, 2, axis=1) == 0.0).all()
    assert "CONTROLLER_JOINTS" not in load_scenario("exo_shoulder_rotation").controller.params
