"""The one-joint example device of docs/own-device.md, closed-loop: a profile, its URDF file and
a scenario are all a user adds; the rig generates the one-joint catalogue and builds the
one-joint firmware core itself."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rig import Run, load_scenario, read_log
from rig.cli import main
from rig.faults import parse_fault
from rig.scenario import SCENARIO_DIR, ScenarioError

pytestmark = pytest.mark.firmware

SAFE = 2


def _scenario(seconds: float = 4.0):  # type: ignore[no-untyped-def]
    sc = load_scenario("one_joint_swing")
    sc.duration = seconds
    return sc


def test_the_one_joint_example_tracks_its_swing_closed_loop(tmp_path: Path) -> None:
    res = Run(_scenario(), tmp_path / "native", firmware="native").execute()
    assert res.error is None and res.passed, res.failures
    lg = read_log(res.log)
    assert lg.n_joints == 1 and lg.joint_names == ["swing"]
    assert lg["q"].shape == (4000, 1)  # a joint axis, also for one joint
    assert lg["adc"].shape == (4000, 2)  # pot1, cur1
    q = np.degrees(np.ravel(lg["q"]))
    assert q.max() > 29.0  # it went there: the swing to +30 deg at 2.5 s
    assert (lg["fw_state"] != SAFE).all()
    assert res.metrics["rmse_deg"][0] < 1.0 and len(res.metrics["rmse_deg"]) == 1


def test_the_one_joint_example_is_the_same_run_in_process(tmp_path: Path) -> None:
    pty = Run(_scenario(2.0), tmp_path / "native", firmware="native").execute()
    inproc = Run(_scenario(2.0), tmp_path / "inproc", firmware="inproc").execute()
    assert pty.error is None and inproc.error is None
    assert Path(pty.log).read_bytes() == Path(inproc.log).read_bytes()


def test_an_open_pot_on_the_one_joint_example_goes_safe(tmp_path: Path) -> None:
    res = Run(_scenario(2.0), tmp_path, firmware="inproc",
              faults=[parse_fault("pot1:open@1.0s", n_joints=1)]).execute()
    lg = read_log(res.log)
    t = lg["t"]
    assert (lg["fw_state"][t < 1.0] != SAFE).all()
    assert (lg["fw_state"][t > 1.005] == SAFE).all()  # SR-1 within its 5 ms


def test_a_second_joint_named_on_the_one_joint_example_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run", "one_joint_swing", "--duration", "0.1", "--fault", "pot2:open@0.05s",
                 "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "pot2" in err and "pot1" in err and len(err.strip().splitlines()) == 1
    bad = tmp_path / "two.toml"
    bad.write_text((SCENARIO_DIR / "one_joint_swing.toml").read_text().replace(
        "[0.0, 0.0],\n  [1.0, 0.0],", "[0.0, 0.0, 0.0],\n  [1.0, 0.0],", 1))
    with pytest.raises(ScenarioError, match="waypoints"):
        load_scenario(bad)


def test_a_device_of_ones_own_lives_beside_its_scenario(tmp_path: Path) -> None:
    """What docs/own-device.md tells a user to do: a folder of their own with the profile, its
    URDF file and a scenario naming the profile by its file name."""
    from virtual_device.profile import PROFILE_DIR

    mine = tmp_path / "my_device"
    mine.mkdir()
    (mine / "my_pendulum.urdf").write_text((PROFILE_DIR / "one_joint_example.urdf").read_text())
    (mine / "my_pendulum.toml").write_text((PROFILE_DIR / "one_joint_example.toml").read_text().replace(
        'urdf = "one_joint_example.urdf"', 'urdf = "my_pendulum.urdf"').replace(
        'name = "one-joint example (pendulum)"', 'name = "my pendulum"'))
    (mine / "swing.toml").write_text((SCENARIO_DIR / "one_joint_swing.toml").read_text().replace(
        'profile = "one_joint_example"', 'profile = "my_pendulum.toml"'))
    sc = load_scenario(mine / "swing.toml")
    assert Path(sc.profile) == mine / "my_pendulum.toml"
    sc.duration = 1.0
    res = Run(sc, tmp_path / "out", firmware="inproc").execute()
    assert res.error is None and res.passed, res.failures
    assert read_log(res.log).joint_names == ["swing"]
    (mine / "other.toml").write_text((mine / "swing.toml").read_text().replace(
        '"my_pendulum.toml"', '"missing.toml"'))
    with pytest.raises(ScenarioError, match=r"no file 'missing\.toml' next to the scenario"):
        load_scenario(mine / "other.toml")
    (mine / "escape.toml").write_text((mine / "swing.toml").read_text().replace(
        '"my_pendulum.toml"', '"../my_device/my_pendulum.toml"'))
    with pytest.raises(ScenarioError, match="expected a name"):
        load_scenario(mine / "escape.toml")


def test_the_hil_api_on_the_one_joint_example(tmp_path: Path) -> None:
    from rig.hil import Hil, HilUsageError

    h = Hil(tmp_path, firmware="inproc")
    r = h.run("one_joint_swing", duration=1.5, faults=[h.fault("pot1:open@1.0s")])
    r.expect("fw_state == SAFE", after="fault 0", within="5ms")
    r.assert_max("|e1|", 1.0, window="0s-0.99s")
    with pytest.raises(HilUsageError, match="pot2"):
        h.run("one_joint_swing", duration=0.5, faults=[h.fault("pot2:open@0.2s")])
    with pytest.raises(HilUsageError, match="q2"):
        r.assert_max("|q2|", 1.0)
