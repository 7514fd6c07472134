"""The [FSMC-exo] exoskeleton as data and as a PyBullet model (sim/exoskeleton.py, standalone).

The numbers the hand calculations use come from the profile's tables (de Leva 1996 and the
[E] exoskeleton parts), not from the model under test.
"""

from __future__ import annotations

import ast
import math
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest

from sim.exoskeleton import GRAVITY, ExoModel, ExoPlant, bowden_efficiency, bowden_stiffness, drive_limits
from virtual_device.profile import PROFILE_DIR, Profile, load_profile, profile_from_text

ROOT = Path(__file__).resolve().parents[1]
PROFILE_FILE = PROFILE_DIR / "upper_limb_exoskeleton.toml"
NAMES = ["shoulder_flexion", "shoulder_abduction", "shoulder_rotation", "elbow_flexion",
         "forearm_pronation", "wrist_flexion", "wrist_deviation"]


@pytest.fixture(scope="module")
def profile() -> Profile:
    return load_profile("upper_limb_exoskeleton")


@pytest.fixture(scope="module")
def model(profile: Profile) -> ExoModel:
    return ExoModel.from_profile(profile)


@pytest.fixture
def plant(profile: Profile) -> Iterator[ExoPlant]:
    p = ExoPlant(profile, balance=None)
    yield p
    p.close()


def _edited(edit: dict[str, str]) -> Profile:
    """The profile with whole lines replaced (key at the start of a line -> new line)."""
    text = PROFILE_FILE.read_text()
    for key, line in edit.items():
        text, n = re.subn(rf"^{re.escape(key)} = .*$", line, text, flags=re.M)
        assert n >= 1, f"no line {key!r} in the profile"
    return profile_from_text(text, "edited.toml")


def _random_poses(model: ExoModel, n: int, seed: int) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    return [[float(rng.uniform(j.lower, j.upper)) for j in model.joints] for _ in range(n)]


# -- the profile -------------------------------------------------------------------------------
def test_every_shipped_profile_loads_and_the_orthosis_is_unchanged(profile: Profile) -> None:
    """A second profile in the folder breaks neither the loader nor the default profile."""
    for f in sorted(PROFILE_DIR.glob("*.toml")):
        assert load_profile(f.stem).params, f
    assert profile.joints == NAMES
    orth = load_profile("cervical_orthosis")
    assert orth.joints == ["frontal", "sagittal"]
    assert orth["motor.ratio"] == 248.98
    assert all(p.source.strip() for p in profile.params.values())


def test_the_rig_runs_the_exoskeleton_and_checks_its_scenarios(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    """The profile runs in the loop (device.status = "loop", tests/test_exo_loop.py runs it): an
    orthosis scenario moved onto it is refused in one line for its 2-joint waypoints, never run on
    the orthosis's numbers; `rig list` shows both devices with what the rig does with each."""
    from rig.cli import main  # the rig itself, from a test: the model under sim/ does not import it

    text = (ROOT / "scenarios" / "lateral_bending.toml").read_text()
    edited = text.replace('profile = "cervical_orthosis"', 'profile = "upper_limb_exoskeleton"')
    assert edited != text
    f = tmp_path / "exo.toml"
    f.write_text(edited)
    assert main(["check", str(f)]) == 2
    err = capsys.readouterr().err
    assert "therapy.waypoints: expected a list of 1 to 64 waypoints [t_s, q1_deg" in err
    assert "([FSMC-exo] upper-limb exoskeleton: 7 joints)" in err and "Traceback" not in err
    assert main(["check", str(ROOT / "scenarios" / "exo_shoulder_rotation.toml")]) == 0
    capsys.readouterr()
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "cervical_orthosis" in out and "2 joints" in out and "runs in the loop" in out
    assert "upper_limb_exoskeleton" in out and "7 joints" in out and "model only" not in out


def test_a_profile_status_other_than_loop_or_model_is_refused(tmp_path: Path) -> None:
    from virtual_device.profile import ProfileError, profile_from_text

    prof = profile_from_text('[device]\nname = "x"\njoints = ["a"]\nstatus = "beta"\n', tmp_path / "x.toml")
    with pytest.raises(ProfileError, match=r'device.status: expected "loop" or "model", got \'beta\''):
        _ = prof.status


def test_the_model_does_not_import_the_rig() -> None:
    tree = ast.parse((ROOT / "sim" / "exoskeleton.py").read_text())
    mods = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    mods |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not {m for m in mods if m.split(".")[0] == "rig"}


def test_derived_transmission_numbers_match_their_derivations(profile: Profile) -> None:
    assert bowden_efficiency(profile) == pytest.approx(math.exp(-0.1 * math.pi))
    assert profile["bowden.efficiency"] == pytest.approx(bowden_efficiency(profile), abs=5e-3)
    assert profile["bowden.torsional_stiffness"] == pytest.approx(bowden_stiffness(profile), rel=1e-3)
    # 2 r^2 E A / (L (1 + h)) by hand: 2 * 0.04^2 * 1e11 * pi 0.003^2 / 4 / (1.2 * 2)
    assert bowden_stiffness(profile) == pytest.approx(2 * 0.04**2 * 1e11 * math.pi * 0.003**2 / 4 / 2.4)
    # the cable's tension at the servo's peak (at the gearhead, before the cable's losses)
    tension = 4.46 * 40 * 0.85 / profile.number("bowden.pulley_radius")
    assert tension == pytest.approx(3791.0)


def test_the_drives_outrun_gravity(profile: Profile, model: ExoModel) -> None:
    """Peak joint torques (servo 4.46 N.m x 40 x 0.85 x 0.73; JGA25 stall) against the largest
    gravity torque over random poses. The unbalanced hand (0.37 N.m) is within the JGA25's stall
    torque but above its [E] rated 0.25 N.m: a long hold with the hand level overloads the
    estimated gearmotor (docs/exoskeleton.md)."""
    worst = np.max(np.abs([model.gravity_torque(q) for q in _random_poses(model, 100, seed=3)]), axis=0)
    for j, joint in enumerate(model.joints):
        lim = drive_limits(profile, joint)
        assert lim.peak > worst[j], joint.name
    servo = drive_limits(profile, model.joints[0])
    assert servo.peak == pytest.approx(4.46 * 40 * 0.85 * math.exp(-0.1 * math.pi))
    assert servo.rated == pytest.approx(1.27 * 40 * 0.85 * math.exp(-0.1 * math.pi))
    wrist = drive_limits(profile, model.joints[6])
    assert wrist.rated < GRAVITY * model.first_moment("hand") < wrist.peak


# -- the URDF and the masses --------------------------------------------------------------------
def test_urdf_has_seven_revolute_joints_with_the_profiles_names_and_limits(
        profile: Profile, plant: ExoPlant) -> None:
    assert plant.n == 7
    assert plant.names == NAMES
    assert plant.joint_types() == [pb.JOINT_REVOLUTE] * 7
    for name, (lo, hi) in zip(NAMES, plant.joint_limits(), strict=True):
        want = profile.vector(f"{name}.limits", 2)
        assert (math.degrees(lo), math.degrees(hi)) == pytest.approx(want, abs=1e-6), name
        anat = profile.vector(f"{name}.anatomical_range", 2)
        assert anat[0] <= want[0] < want[1] <= anat[1], f"{name}: end stops outside the anatomical range"


def test_segment_masses_and_lengths_follow_de_leva(profile: Profile, model: ExoModel,
                                                   plant: ExoPlant) -> None:
    body = 60.0
    assert model.human["upper_arm"].mass == pytest.approx(body * 0.0271)
    assert model.human["forearm"].mass == pytest.approx(body * 0.0162)
    assert model.human["hand"].mass == pytest.approx(body * 0.0061)
    assert sum(h.mass for h in model.human.values()) == pytest.approx(2.964)
    assert model.lengths["upper_arm"] == pytest.approx(0.2817 * 1.70 / 1.741)
    assert model.lengths["forearm"] == pytest.approx(0.2689 * 1.70 / 1.741)
    exo = sum(profile.number(k) for k in profile.params
              if k.startswith("exo_links.") and k.endswith("_mass"))
    assert exo == pytest.approx(2.5)
    assert sum(plant.link_masses()) == pytest.approx(2.964 + exo)
    assert model.total_mass == pytest.approx(2.964 + exo)


# -- gravity ------------------------------------------------------------------------------------
def _arm_forward_by_hand(profile: Profile) -> list[float]:
    """Holding torques with the straight arm held forward (shoulder flexion 90 deg): the parts
    on a horizontal line, each at its distance d from the shoulder; G = g sum m d per joint."""
    scale = 1.70 / 1.741
    lu, lf, lh = 0.2817 * scale, 0.2689 * scale, 0.0862 * scale
    e = {k.split(".", 1)[1]: profile.number(k) for k in profile.params if k.startswith("exo_links.")}
    upper = [(60 * 0.0271, 0.5772 * lu), (e["upper_arm_mass"], lu / 2), (e["elbow_mass"], lu),
             (e["shoulder_mass"], 0.0)]
    fore = [(e["forearm_mass"], lu + lf / 2), (60 * 0.0162, lu + 0.4574 * lf), (e["wrist_mass"], lu + lf)]
    hand = [(e["wrist_cross_mass"], lu + lf), (60 * 0.0061, lu + lf + 0.79 * lh),
            (e["hand_mass"], lu + lf + 0.79 * lh)]
    g = 9.81
    shoulder = g * sum(m * d for m, d in upper + fore + hand)
    elbow = g * sum(m * (d - lu) for m, d in fore + hand)
    wrist = g * sum(m * (d - lu - lf) for m, d in hand)
    # flexion, deviation and the elbow turn about horizontal axes; abduction and wrist flexion
    # now turn about vertical ones; the two long-axis rotations carry masses on their axes
    return [shoulder, 0.0, 0.0, elbow, 0.0, 0.0, wrist]


def test_gravity_torque_matches_a_hand_calculation(profile: Profile, model: ExoModel,
                                                   plant: ExoPlant) -> None:
    q = [math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    want = _arm_forward_by_hand(profile)
    assert want[0] == pytest.approx(15.7, abs=0.05)  # N.m: the number docs/exoskeleton.md quotes
    assert plant.inverse_dynamics(q) == pytest.approx(want, abs=1e-6)
    assert model.gravity_torque(q) == pytest.approx(want, abs=1e-9)


def test_the_analytic_gravity_equals_pybullets_in_any_pose(model: ExoModel, plant: ExoPlant) -> None:
    for q in _random_poses(model, 25, seed=11):
        assert model.gravity_torque(q) == pytest.approx(plant.inverse_dynamics(q), abs=1e-6)


# -- the balance --------------------------------------------------------------------------------
def test_ideal_balance_leaves_only_the_unbalanced_hand(model: ExoModel) -> None:
    hand = GRAVITY * model.first_moment("hand")
    assert hand == pytest.approx(0.369, abs=0.001)
    worst_g = worst_left = 0.0
    for q in _random_poses(model, 100, seed=5):
        g = model.gravity_torque(q)
        left = g - model.balance_torque(q, ideal=True)
        assert left == pytest.approx(model.unbalanced_torque(q), abs=1e-9)
        worst_g = max(worst_g, float(np.max(np.abs(g))))
        worst_left = max(worst_left, float(np.max(np.abs(left))))
    assert worst_left <= hand + 1e-12
    assert worst_g > 10.0
    assert worst_left < 0.04 * worst_g  # the springs take over 96 % of the largest gravity torque


def test_ideal_balance_of_every_segment_cancels_gravity() -> None:
    m = ExoModel.from_profile(_edited({
        "segments": 'segments = { value = ["upper_arm", "forearm", "hand"], unit = "-", source = "test" }',
        "forearm_attachment": 'forearm_attachment = { value = 0.16, unit = "m", source = "test" }\n'
                              'hand_anchor = { value = 0.03, unit = "m", source = "test" }\n'
                              'hand_attachment = { value = 0.05, unit = "m", source = "test" }'}))
    for q in _random_poses(m, 100, seed=7):
        assert m.balance_torque(q, ideal=True) == pytest.approx(m.gravity_torque(q), abs=1e-9)
        assert np.max(np.abs(m.unbalanced_torque(q))) == 0.0


def test_the_real_springs_error_has_the_stated_size(model: ExoModel) -> None:
    """Free length l0 = 5 mm, stiffness +5 %: tau_real = (1 + e)(1 - l0/|s|) tau_ideal."""
    arm = next(s for s in model.springs if s.segment == "upper_arm")
    assert (arm.anchor, arm.attachment, arm.free_length) == (0.10, 0.20, 0.005)
    assert arm.k == pytest.approx(1.05 * arm.k_ideal)
    # upper arm horizontal: |s| = sqrt(a^2 + r^2) = 0.2236 m, the error -0.05 + 1.05 * 0.005/0.2236
    q = [math.pi / 2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    frac = -0.05 + 1.05 * 0.005 / math.hypot(0.10, 0.20)
    assert frac == pytest.approx(-0.0265, abs=1e-4)
    assert model.balance_error_fraction(q, arm) == pytest.approx(frac)
    # the elbow's torque comes from the forearm's spring alone; the shoulder's from both
    fore = next(s for s in model.springs if s.segment == "forearm")
    ideal, real = model.balance_torque(q, ideal=True), model.balance_torque(q)
    f_fore = model.balance_error_fraction(q, fore)
    assert real[3] == pytest.approx((1 - f_fore) * ideal[3])
    arm_share = GRAVITY * model.first_moment("upper_arm")  # the upper arm's spring at the shoulder
    assert real[0] - ideal[0] == pytest.approx(-frac * arm_share - f_fore * (ideal[0] - arm_share))
    # bound over all poses: |e| + (1 + e) l0 / |a - r| (the spring shortest with the segment up)
    bound = 0.05 + 1.05 * 0.005 / 0.10
    for q in _random_poses(model, 100, seed=9):
        assert abs(model.balance_error_fraction(q, arm)) <= bound + 1e-12


# -- the plant ----------------------------------------------------------------------------------
def test_torque_control_has_no_hidden_motors(profile: Profile) -> None:
    """Without gravity one step of a torque from rest gives qd = M^-1 tau dt: the default
    velocity motors are off and nothing damps."""
    p = ExoPlant(profile, balance=None, gravity=False)
    try:
        q0 = [0.3, 0.4, 0.1, 0.8, 0.2, 0.1, 0.05]
        p.reset(q0)
        tau = [2.0, -1.0, 0.5, 1.0, 0.1, 0.05, 0.02]
        mass = np.asarray(pb.calculateMassMatrix(p.body, q0, physicsClientId=p._cid))
        _, qd = p.step(tau)
        assert np.asarray(qd) == pytest.approx(np.linalg.solve(mass, tau) * p.dt, rel=1e-6, abs=1e-9)
        assert p.dt == 1e-3
    finally:
        p.close()


def _swing(p: ExoPlant, q0: list[float], steps: int) -> tuple[float, float, float]:
    """(largest |E - E0|, the potential energy's range, the smallest margin to a stop) of a
    passive swing from rest at q0."""
    lim = np.asarray(p.joint_limits())
    p.reset(q0)
    e0 = p.energy()
    drift, pe_low, margin = 0.0, e0, math.inf
    zero = [0.0] * p.n
    for k in range(steps):
        q, _ = p.step(zero)
        qa = np.asarray(q)
        margin = min(margin, float(np.min(np.minimum(qa - lim[:, 0], lim[:, 1] - qa))))
        if k % 5 == 0:
            drift = max(drift, abs(p.energy() - e0))
            pe_low = min(pe_low, p.model.potential_energy(q))
    return drift, e0 - pe_low, margin


def test_a_free_swing_without_damping_conserves_energy() -> None:
    """1 s of a passive 3-D swing from 40/15/-20/50/-10/-10/5 deg. The stops are tested on
    their own below; here they are opened to +-170 deg so the light hand never reaches one
    (with the real ones it strikes the wrist's stops within 0.2 s). PyBullet's integrator is
    first order: the drift is under 2 % of the swing's energy and halves with the step."""
    wide = _edited({"limits": 'limits = { value = [-170.0, 170.0], unit = "deg", source = "test" }'})
    q0 = [math.radians(v) for v in (40, 15, -20, 50, -10, -10, 5)]
    runs = {}
    for dt in (1e-3, 5e-4):
        p = ExoPlant(wide, balance=None, dt=dt)
        try:
            runs[dt] = _swing(p, q0, round(1.0 / dt))
        finally:
            p.close()
    drift, swing, margin = runs[1e-3]
    assert margin > math.radians(30), "the swing reached a stop: the test no longer measures a free swing"
    assert swing > 5.0  # J: a real swing, not a rest
    assert drift < 0.02 * swing
    assert 0.3 < runs[5e-4][0] / drift < 0.7


def test_the_end_stops_hold_a_drive_pushing_into_them(profile: Profile) -> None:
    """Resting on a stop, each drive's peak torque (servo 111 N.m, JGA25 1 N.m at the joint),
    ramped up over 0.1 s and held 0.2 s, the other joints free: the joint never gets more than
    0.2 deg past the stop. The exception is forearm pronation: the servo's peak on the forearm's
    1.4 g.m^2 accelerates it at 77 000 rad/s^2, to PyBullet's 100 rad/s joint-speed clamp within
    a step, and the limit acts from the step after: it may go up to that step's travel
    (100 rad/s x 1 ms = 5.7 deg) past, and stays there (docs/exoskeleton.md)."""
    p = ExoPlant(profile, balance="real")
    try:
        lim = p.joint_limits()
        for j, joint in enumerate(p.model.joints):
            peak = drive_limits(profile, joint).peak
            bound = 100.0 * p.dt if joint.name == "forearm_pronation" else math.radians(0.2)
            for side, sign in ((1, 1.0), (0, -1.0)):
                q0 = [0.3, 0.3, 0.0, 0.8, 0.0, 0.0, 0.0]
                q0[j] = lim[j][side]
                p.reset(q0)
                tau = [0.0] * 7
                past = 0.0
                for k in range(300):
                    tau[j] = sign * peak * min(1.0, k / 100)
                    q, _ = p.step(tau)
                    past = max(past, sign * (q[j] - lim[j][side]))
                assert past <= bound + 1e-9, f"{joint.name}: {math.degrees(past):.3f} deg past the stop"
    finally:
        p.close()


def test_an_end_stop_struck_at_speed_stops_the_joint(profile: Profile) -> None:
    """A runaway drive at its rated torque from mid range: the joint overshoots its stop by at
    most the travel of the step it struck in (PyBullet's limit constraint acts from the next
    step and does not push the overshoot back), and never by more than 6 deg."""
    p = ExoPlant(profile, balance="real")
    try:
        lim = np.asarray(p.joint_limits())
        for j, joint in enumerate(p.model.joints):
            rated = drive_limits(profile, joint).rated
            for sign in (1.0, -1.0):
                p.reset([0.3, 0.3, 0.0, 0.8, 0.0, 0.0, 0.0])
                tau = [0.0] * 7
                tau[j] = sign * rated
                past, speed = np.zeros(7), np.zeros(7)
                reached = -math.inf
                for _ in range(400):
                    q, qd = p.step(tau)
                    qa = np.asarray(q)
                    past = np.maximum(past, np.maximum(lim[:, 0] - qa, qa - lim[:, 1]))
                    speed = np.maximum(speed, np.abs(qd))
                    reached = max(reached, qa[j] - lim[j, 1] if sign > 0 else lim[j, 0] - qa[j])
                assert reached > -1e-3, f"{joint.name} never reached its stop"
                assert np.all(past <= speed * p.dt + math.radians(0.1)), joint.name
                assert np.max(past) < math.radians(6.0), joint.name
    finally:
        p.close()
