"""The record and everything that reads it, for N joints (issue 15): synthetic records of a
1-, 3- and 7-joint device through the recorder, back from the log, into the metrics, the
figures, the condition language, the criteria, the fault vocabulary and the HIL result.

The orthosis (N = 2) is the byte-for-byte check of tests/lockstep_logs.py (two trees); here its
layout is pinned field by field, and each reader is driven by a record whose values are known,
so that every number checked is computed from what was written.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rig.conditions import ConditionError, parse_condition, signal_array, signal_list, signals
from rig.criteria import CriterionError, parse_criterion
from rig.faults import FaultError, FaultSet, parse_fault, targets, when_signals
from rig.metrics import compute_metrics
from rig.recorder import (
    LOG_FORMAT,
    TICK_FIELDS,
    TICK_SCHEMA,
    Recorder,
    layout_from_schema,
    read_log,
    tick_fields,
    tick_layout,
)

RATE = 1000
TICKS = 400
#: the orthosis' record before issue 15, field by field: its layout must not move
ORTHOSIS_FIELDS = [
    ("tick", "uint32", 1), ("t", "float64", 1), ("q", "float64", 2), ("dq", "float64", 2),
    ("q_ref", "float64", 2), ("tau_motor", "float64", 2), ("tau_ext", "float64", 2),
    ("tau_friction", "float64", 2), ("ee", "float64", 3), ("current", "float64", 2),
    ("voltage", "float64", 2), ("adc", "uint16", 4), ("sensor_sent", "uint8", 1), ("diag", "uint8", 1),
    ("duty", "float64", 2), ("enable", "uint8", 2), ("cmd_tick", "int32", 1), ("fw_state", "uint8", 1),
    ("fw_faults", "uint16", 1), ("q_d", "float64", 2), ("tau_cmd", "float64", 2), ("s", "float64", 2),
    ("w", "float64", 1), ("f_hat", "float64", 2), ("k_a", "float64", 2), ("k_b", "float64", 2),
    ("est_tau", "float64", 2), ("est_sigma", "float64", 2), ("fw_bad_frames", "uint16", 1),
    ("link_tx_frames", "uint32", 1), ("link_rx_frames", "uint32", 1), ("link_bad_frames", "uint32", 1),
    ("link_drops", "uint32", 1),
]
JOINT_NAMES = {1: ["elbow"], 3: ["hip", "knee", "ankle"],
               7: ["sh_flex", "sh_abd", "sh_rot", "elb_flex", "elb_pron", "wr_flex", "wr_dev"]}


def _offset_deg(j: int) -> float:
    """The constant tracking error written for joint j (0-based), degrees: distinct per joint."""
    return 0.5 + 0.25 * j


def _columns(n: int, k: int) -> dict[str, Any]:
    """Tick k's values of a synthetic n-joint run, by field (arrays per joint)."""
    t = k / RATE
    q = [0.2 * math.sin(2 * math.pi * (j + 1) * t) for j in range(n)]
    return {
        "tick": k, "t": t, "q": q, "dq": [0.01 * (j + 1) for j in range(n)],
        "q_ref": [q[j] - math.radians(_offset_deg(j)) for j in range(n)],
        "tau_motor": [0.0] * n, "tau_ext": [0.001 * (j + 1) * k for j in range(n)], "tau_friction": [0.0] * n,
        "ee": [0.0, 0.0, 0.1], "current": [0.1 * (j + 1) for j in range(n)],
        "voltage": [2.0] * n,
        # pot j counts 100 j + 1, cur j counts 3000 + j: the channels are told apart below
        "adc": [100 * (j + 1) for j in range(n)] + [3000 + j + 1 for j in range(n)],
        "sensor_sent": 1, "diag": 0, "duty": [0.1 * (j + 1) * (-1) ** k for j in range(n)],
        "enable": [1] * n, "cmd_tick": k - 1, "fw_state": 2 if k >= TICKS // 2 else 1, "fw_faults": 0,
        "q_d": q, "tau_cmd": [0.0] * n, "s": [0.0] * n, "w": 1.0, "f_hat": [0.0] * n, "k_a": [0.0] * n,
        "k_b": [0.0] * n, "est_tau": [0.0] * n, "est_sigma": [0.0] * n, "fw_bad_frames": 0,
        "link_tx_frames": k, "link_rx_frames": k, "link_bad_frames": 0, "link_drops": 0,
    }


def _flat(fields: list[tuple[str, str, int]], cols: dict[str, Any]) -> tuple[Any, ...]:
    out: list[Any] = []
    for name, _, count in fields:
        v = cols[name]
        vs = list(v) if isinstance(v, list) else [v]
        assert len(vs) == count, name
        out.extend(vs)
    return tuple(out)


def _profile_text(n: int) -> str:
    names = ", ".join(f'"{x}"' for x in JOINT_NAMES[n])
    return f'[device]\nname = "synthetic {n}-joint device"\njoints = [{names}]\n'


def write_synthetic(path: Path, n: int, ticks: int = TICKS, controller: str = "ASMC") -> Path:
    """A log of a synthetic n-joint run (the recorder's own layout for n joints)."""
    meta = {"format": LOG_FORMAT, "scenario": f"synthetic{n}", "tick_rate_hz": RATE, "controller": controller,
            "profile_text": _profile_text(n), "faults": ["pot1:open@0.1s"]}
    rec = Recorder(path, meta, n_joints=n, chunk_size=4096)
    fields = rec.layout.fields
    for k in range(ticks):
        rec.tick(k * 1_000_000_000 // RATE, _flat(fields, _columns(n, k)))
    rec.close()
    return path


@pytest.fixture(params=[1, 3, 7], ids=lambda n: f"N{n}")
def n(request: pytest.FixtureRequest) -> int:
    return int(request.param)


# -- the layout ----------------------------------------------------------------------------------
def test_the_orthosis_layout_is_unchanged() -> None:
    assert tick_fields(2) == ORTHOSIS_FIELDS == TICK_FIELDS
    assert tick_layout(2).schema == TICK_SCHEMA
    for line in (b"float64[2] q\n", b"uint16[4] adc\n", b"\nfloat64 w\n"):
        assert line in TICK_SCHEMA


def test_per_joint_fields_have_n_elements_and_the_adc_two_n(n: int) -> None:
    counts = {name: c for name, _, c in tick_fields(n)}
    two = {name: c for name, _, c in ORTHOSIS_FIELDS}
    for name, c in two.items():
        want = 2 * n if name == "adc" else n if c == 2 else c  # 2-joint counts: per joint 2, adc 4, ee 3
        assert counts[name] == want, name
    lay = tick_layout(n)
    assert lay.n_joints == n and lay.dtype["q"].shape == (n,) and lay.dtype["adc"].shape == (2 * n,)
    assert lay.dtype["w"].shape == () and lay.dtype["ee"].shape == (3,)
    # the schema says N, and the reader takes the layout from it
    back = layout_from_schema(lay.schema)
    assert back is not None and back.dtype == lay.dtype and back.n_joints == n
    assert f"float64[{n}] q\n".encode() in lay.schema


def test_a_joint_count_outside_the_range_is_refused_in_one_line() -> None:
    for bad in (0, -1, 65, 2.0, True):
        with pytest.raises(ValueError, match=r"^tick record: n_joints must be a whole number 1\.\.64") as exc:
            tick_fields(bad)  # type: ignore[arg-type]
        assert "\n" not in str(exc.value)


def test_a_schema_that_is_not_a_record_of_this_rig_is_no_layout() -> None:
    assert layout_from_schema(b"") is None
    assert layout_from_schema(b"float64 t\nfloat64 w") is None  # no q
    assert layout_from_schema(b"float64[2] q\nstring name") is None
    assert layout_from_schema(b"float64[2] q\nfloat64[2] q") is None  # a field twice


# -- recorder -> log ------------------------------------------------------------------------------
def test_the_log_reads_back_in_its_own_layout(tmp_path: Path, n: int) -> None:
    lg = read_log(write_synthetic(tmp_path / "run.mcap", n))
    assert lg.complete and len(lg) == TICKS and lg.n_joints == n
    assert lg.joint_names == JOINT_NAMES[n]
    for k in (0, 123, TICKS - 1):
        cols = _columns(n, k)
        row = lg.ticks[k]
        for name, _, _ in tick_fields(n):
            got, want = np.atleast_1d(row[name]).astype(float), np.atleast_1d(cols[name]).astype(float)
            assert np.allclose(got, want), name


def test_a_log_without_a_profile_names_its_joints_by_number(tmp_path: Path) -> None:
    p = tmp_path / "run.mcap"
    rec = Recorder(p, {"format": LOG_FORMAT}, n_joints=3)
    rec.tick(0, _flat(rec.layout.fields, _columns(3, 0)))
    rec.close()
    assert read_log(p).joint_names == ["joint 1", "joint 2", "joint 3"]


def test_a_log_cut_before_its_first_tick_takes_the_profiles_joint_count(tmp_path: Path) -> None:
    p = tmp_path / "run.mcap"
    rec = Recorder(p, {"format": LOG_FORMAT, "profile_text": _profile_text(7)}, n_joints=7)
    rec.close()
    lg = read_log(p)
    assert len(lg) == 0 and lg.n_joints == 7


def test_the_recorder_refuses_a_layout_and_joint_count_that_disagree(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="the layout has 3 joints, n_joints says 2"):
        Recorder(tmp_path / "x.mcap", {}, n_joints=2, layout=tick_layout(3))


# -- metrics ----------------------------------------------------------------------------------
def test_metrics_cover_every_joint(tmp_path: Path, n: int) -> None:
    lg = read_log(write_synthetic(tmp_path / "run.mcap", n))
    m = compute_metrics(lg.ticks, 1.0 / RATE)
    for key in ("rmse_deg", "max_err_deg", "energy_j", "chattering_tv_per_s", "chattering_rms_dudt",
                "chattering_hf_fraction"):
        assert len(m[key]) == n, key
    for j in range(n):
        assert m["rmse_deg"][j] == pytest.approx(_offset_deg(j), rel=1e-9)
        assert m["max_err_deg"][j] == pytest.approx(_offset_deg(j), rel=1e-9)
        # |V i| dt summed: 2 V x 0.1 (j+1) A over TICKS ms
        assert m["energy_j"][j] == pytest.approx(2.0 * 0.1 * (j + 1) * TICKS / RATE, rel=1e-9)
    assert m["safe_ticks"] == TICKS - TICKS // 2


# -- the condition language ---------------------------------------------------------------------
def test_the_signals_are_the_devices(tmp_path: Path, n: int) -> None:
    tk = read_log(write_synthetic(tmp_path / "run.mcap", n)).ticks
    names = signals(n)
    for stem in ("q", "dq", "e", "current", "duty", "tau_ext", "adc_pot", "adc_cur", "enable", "k_a"):
        assert f"{stem}{n}" in names and f"{stem}{n + 1}" not in names
    # adc_pot j and adc_cur j are their own channels (pot1..potN, then cur1..curN)
    for j in range(1, n + 1):
        assert np.all(signal_array(tk, f"adc_pot{j}") == 100 * j)
        assert np.all(signal_array(tk, f"adc_cur{j}") == 3000 + j)
        assert np.allclose(signal_array(tk, f"e{j}"), _offset_deg(j - 1))
    with pytest.raises(ConditionError) as exc:
        signal_array(tk, f"q{n + 1}")
    msg = str(exc.value)
    assert "\n" not in msg and f"'q{n + 1}'" in msg and f"{n} joint" in msg
    assert (f"q1..q{n}" if n > 1 else "q1") in msg


def test_a_condition_names_only_the_devices_joints(n: int) -> None:
    c = parse_condition(f"|q{n}| > 10deg", n)
    assert c.signal == f"q{n}" and c.value == 10.0
    with pytest.raises(ConditionError, match=rf"^condition '\|q{n + 1}\| > 10deg': unknown signal "
                                             rf"'q{n + 1}': the device has {n} joints?: "
                                             r"its q signals? (is|are) q1"):
        parse_condition(f"|q{n + 1}| > 10deg", n)


def test_q3_on_the_orthosis_names_the_valid_range() -> None:
    with pytest.raises(ConditionError) as exc:
        parse_condition("q3 > 1deg")  # the default device: the orthosis
    assert str(exc.value) == ("condition 'q3 > 1deg': unknown signal 'q3': the device has 2 joints: its q "
                              "signals are q1..q2")


def test_an_unknown_signal_lists_the_devices_signals_compactly() -> None:
    with pytest.raises(ConditionError) as exc:
        parse_condition("torque > 1", 7)
    msg = str(exc.value)
    assert "q1..q7, dq1..dq7" in msg and "adc_cur1..adc_cur7" in msg and "\n" not in msg
    assert signal_list(2).startswith("t, q1, q2, dq1, dq2, e1, e2")


def test_a_condition_evaluates_on_the_record(tmp_path: Path, n: int) -> None:
    tk = read_log(write_synthetic(tmp_path / "run.mcap", n)).ticks
    on = parse_condition(f"e{n} > {_offset_deg(n - 1) - 0.01!r}", n).on_log(tk)
    assert on.all()
    assert parse_condition("fw_state == SAFE", n).on_log(tk).sum() == TICKS - TICKS // 2


def test_criteria_take_the_devices_signals(tmp_path: Path, n: int) -> None:
    tk = read_log(write_synthetic(tmp_path / "run.mcap", n)).ticks
    c = parse_criterion({"name": "last joint", "max": f"|e{n}|", "below": 10.0}, 0, 0, n)
    got = c.evaluate(tk, [], TICKS / RATE)
    assert got["passed"] and got["value"] == pytest.approx(_offset_deg(n - 1)) and got["unit"] == "deg"
    with pytest.raises(CriterionError, match=rf"^max: unknown signal 'tau_ext{n + 1}': the device has {n}"):
        parse_criterion({"max": f"|tau_ext{n + 1}|", "below": 1.0}, 0, 0, n)
    r = parse_criterion({"after": "fault 0", "expect": f"|q{n}| >= 0deg", "within": "1ms"}, 0, 1, n)
    assert r.evaluate(tk, [0.1], TICKS / RATE)["passed"]


# -- faults --------------------------------------------------------------------------------------
def test_pot3_is_refused_on_the_orthosis_naming_the_targets() -> None:
    with pytest.raises(FaultError) as exc:
        parse_fault("pot3:open@1s")
    assert str(exc.value) == ("fault 'pot3:open@1s': unknown target 'pot3': the device has 2 joints; its "
                              "targets are pot1, pot2, cur1, cur2, bridge1, bridge2, motor1, motor2, supply, "
                              "joint1, joint2, link, firmware")


def test_the_targets_are_the_devices(n: int) -> None:
    names = targets(n)
    for stem in ("pot", "cur", "bridge", "motor", "joint"):
        assert f"{stem}{n}" in names and f"{stem}{n + 1}" not in names
        kind = {"bridge": "fault", "joint": "locked"}.get(stem, "open")
        f = parse_fault(f"{stem}{n}:{kind}", n_joints=n)
        assert f.index == n - 1
        with pytest.raises(FaultError, match=rf"unknown target '{stem}{n + 1}': the device has {n} joint"):
            parse_fault(f"{stem}{n + 1}:open", n_joints=n)
    assert {"supply", "link", "firmware"} <= set(names)
    assert len(when_signals(n)) == 4 * n + 2


def test_a_signal_fault_acts_on_its_own_channel(n: int) -> None:
    """pot j is ADC channel j-1, cur j channel N+j-1: opening each zeroes that count only."""
    counts = tuple([100 * (j + 1) for j in range(n)] + [3000 + j + 1 for j in range(n)])
    for spec, channel in ((f"pot{n}:open", n - 1), (f"cur{n}:open", 2 * n - 1), ("cur1:short_supply", n)):
        fs = FaultSet([parse_fault(spec, n_joints=n)], seed=1)
        fs.bind(_Device(n), None, None)
        fs.begin_tick(0, 0.0, None)
        out = fs.adc(0, 0.0, counts)
        want = list(counts)
        want[channel] = 4095 if "supply" in spec else 0
        assert out == tuple(want), spec


def test_a_fault_the_run_device_does_not_have_is_refused_at_bind() -> None:
    """A fault parsed for a 3-joint device, bound to the orthosis' 2 joints: one line."""
    fs = FaultSet([parse_fault("cur1:noise=2"), parse_fault("pot3:open", n_joints=3)], seed=1)
    with pytest.raises(FaultError) as exc:
        fs.bind(_Device(2), None, None)
    assert str(exc.value).startswith("fault 1 `pot3:open`: unknown target 'pot3': the device has 2 joints; "
                                     "its targets are pot1, pot2, cur1, cur2,")
    fs = FaultSet([parse_fault("bridge1:fault", when=parse_condition("|q3| > 1deg", 3), n_joints=3)], seed=1)
    with pytest.raises(FaultError, match=r"^fault 0 `bridge1:fault`: when `\|q3\| > 1deg` names 'q3'"):
        fs.bind(_Device(2), None, None)


def test_a_when_signal_of_a_joint_the_device_has(n: int) -> None:
    f = parse_fault("bridge1:fault", when=parse_condition(f"|current{n}| > 1", n), n_joints=n)
    assert f.schedule.when is not None and f.schedule.when.signal == f"current{n}"


class _Device:
    """The joints a FaultSet binds to (their count is all a signal fault needs)."""

    def __init__(self, n: int) -> None:
        self.joints = [object()] * n


# -- figures ----------------------------------------------------------------------------------------
def _visible(fig: Any) -> list[Any]:
    return [ax for ax in fig.get_axes() if ax.get_visible()]


def test_the_figures_have_a_panel_per_joint(tmp_path: Path, n: int) -> None:
    import matplotlib.pyplot as plt

    from rig.figures import (
        adc_figure,
        angles_figure,
        currents_figure,
        duty_figure,
        patient_figure,
        write_figures,
    )

    lg = read_log(write_synthetic(tmp_path / "run.mcap", n))
    fig = angles_figure(lg, "t")
    axes = _visible(fig)
    assert len(axes) == n + 1  # a panel per joint and the errors
    labels = [ax.get_ylabel() for ax in axes[:n]]
    assert labels == [f"q{j + 1} {JOINT_NAMES[n][j]} (deg)" for j in range(n)]
    assert len(axes[n].get_lines()) == n  # e1..eN
    assert all(ax.get_shared_x_axes().joined(axes[0], ax) for ax in axes)  # one time axis
    if n > 4:  # many joints: two columns, the figure no taller than it is readable
        assert len({round(ax.get_position().x0, 3) for ax in axes}) == 2
        assert fig.get_size_inches()[1] <= 2.3 * (n + 1)
    plt.close(fig)
    for build, panels in ((duty_figure, n), (currents_figure, 2 * n), (adc_figure, 2 * n),
                          (patient_figure, n + 1)):
        fig = build(lg, "t")
        assert len(_visible(fig)) == panels, build.__name__
        plt.close(fig)
    fig = adc_figure(lg, "t")
    ys = {ax.get_ylabel(): ax.get_lines()[0].get_ydata() for ax in _visible(fig)}
    assert np.all(ys[f"cur{n} (counts)"] == 3000 + n) and np.all(ys[f"pot{n} (counts)"] == 100 * n)
    plt.close(fig)
    paths = write_figures(lg, tmp_path / "fig", "synthetic", patient=True, link=True)
    assert [p.name for p in paths] == ["angles.png", "duty.png", "currents.png", "adc.png", "patient.png",
                                       "link.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)


def test_no_panel_or_legend_runs_into_the_figures_title(tmp_path: Path, n: int) -> None:
    import matplotlib.pyplot as plt

    from rig.figures import angles_figure, lay_out

    lg = read_log(write_synthetic(tmp_path / "run.mcap", n))
    fig = angles_figure(lg, "a title as long as a run's: scenario, controller and its fixtures " * 2)
    lay_out(fig)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    title = fig._suptitle.get_window_extent(r)
    for ax in _visible(fig):
        boxes = [ax.get_tightbbox(r)] + ([ax.get_legend().get_window_extent(r)] if ax.get_legend() else [])
        assert not any(title.overlaps(b) for b in boxes), ax.get_ylabel()
    plt.close(fig)


# -- the HIL result -----------------------------------------------------------------------------------
def test_the_hil_result_reads_n_joints(tmp_path: Path, n: int) -> None:
    from rig.hil import HilAssertionError, HilResult, HilUsageError

    log = write_synthetic(tmp_path / "run.mcap", n)
    r = HilResult(metrics={}, log=log, out_dir=tmp_path / "out", draw=False)
    assert r.n_joints == n
    assert np.allclose(r.signal(f"|e{n}|"), _offset_deg(n - 1))
    rmse = r.assert_rmse(max_deg=10.0)  # every joint by default
    assert rmse == pytest.approx([_offset_deg(j) for j in range(n)])
    rms_text = f"{_offset_deg(n - 1):.3f}"
    with pytest.raises(HilAssertionError, match=rf"RMSE of q{n} against q_ref is {rms_text} deg"):
        r.assert_rmse(max_deg=_offset_deg(n - 1) - 0.01, joints=(n,))
    with pytest.raises(HilUsageError, match=rf"joints=\({n + 1},\): the device has joint"):
        r.assert_rmse(max_deg=1.0, joints=(n + 1,))
    with pytest.raises(HilUsageError, match=rf"unknown signal 'q{n + 1}': the device has {n} joint"):
        r.signal(f"q{n + 1}")
    with pytest.raises(HilUsageError, match=rf"assert_holds: condition 'q{n + 1} > 0': unknown signal"):
        r.assert_holds(f"q{n + 1} > 0")
    r.assert_max(f"|q{n}|", below="12deg")
    assert r.checks[-1].unit == "deg"


def test_a_criterion_on_a_joint_the_record_lacks_fails_saying_so(tmp_path: Path) -> None:
    """Parsed for 3 joints, judged on a 1-joint record: failed with the reason, not a crash
    after the run."""
    tk = read_log(write_synthetic(tmp_path / "run.mcap", 1)).ticks
    for table, faults in (({"name": "c", "max": "|q3|", "below": 1.0}, 0),
                          ({"name": "c", "after": "fault 0", "expect": "|q3| >= 0deg", "within": "1ms"}, 1)):
        got = parse_criterion(table, 0, faults, 3).evaluate(tk, [0.1], TICKS / RATE)
        assert not got["passed"] and got["value"] is None
        assert got["why"] == "unknown signal 'q3': the device has 1 joint: its q signal is q1"


@pytest.mark.parametrize("n", [4, 7, 8])
def test_a_wide_fault_word_fits_the_record(n: int) -> None:
    """COMMAND.faults has max(14, 6 + 3N) bits for N pwm joints (docs/protocol.md): from four
    joints on, its JOINT_LIMIT and INTERACTION bits are past bit 15, and the record keeps them."""
    from firmware_link.catalogue import catalogue_for_joints
    from rig.recorder import tick_layout

    command = catalogue_for_joints(n)["COMMAND"]
    bits = command.signals[command.index["faults"]].length
    lay = tick_layout(n)
    values = [0] * len(lay.fields)
    names = [name for name, _, _ in lay.fields]
    flat: list[object] = []
    for (name, t, c), v in zip(lay.fields, values, strict=True):
        top = (1 << bits) - 1 if name == "fw_faults" else 0
        flat.extend([float(v) if t == "float64" else top] * c)
    rec = np.frombuffer(lay.struct.pack(*flat), dtype=lay.dtype)
    assert int(rec["fw_faults"][0]) == (1 << bits) - 1 and "fw_faults" in names


def test_the_orthosis_fault_word_stays_16_bits() -> None:
    from rig.recorder import tick_layout

    assert {name: t for name, t, _ in tick_layout(2).fields}["fw_faults"] == "uint16"
    assert {name: t for name, t, _ in tick_layout(3).fields}["fw_faults"] == "uint16"
