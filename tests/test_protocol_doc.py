"""docs/protocol.md against the firmware: the PARAM table's ranges, and the open questions it decides."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from firmware_link import load_catalogue
from firmware_link.devicecat import EXTRA_JOINT_PARAMS, JOINT_PARAMS, DeviceSpec, param_ids
from firmware_link.links import PtyLink
from rig.conform.session import Session
from rig.processes import FirmwareProcess
from tests.protocol_doc import accepts, extra_param_table, param_table, probes

BAD_PARAM_VALUE = 5


def test_the_table_lists_every_catalogue_parameter_once() -> None:
    table = param_table()
    ids = load_catalogue().choices("PARAM", "param_id")
    assert {n: p.id for n, p in table.items()} == ids
    for p in table.values():
        assert accepts(p.range, p.default), f"{p.name}: the default {p.default} is outside {p.range}"


def test_the_torque_table_lists_every_extra_parameter_once() -> None:
    """The torque class's and the extras' table: exactly the PARAMs a device of two torque joints
    with the F/T sensor and the dead-man has beyond the orthosis's (less CUR1/CUR2: it has no
    current sensor)."""
    spec = DeviceSpec(2, ("torque", "torque"), ft_sensor=True, deadman=True)
    today = load_catalogue().choices("PARAM", "param_id")
    extra = {n: i for n, i in param_ids(spec) if n not in today}
    assert {n: p.id for n, p in extra_param_table().items()} == extra
    for p in extra_param_table().values():
        assert accepts(p.range, p.default), f"{p.name}: the default {p.default} is outside {p.range}"


@pytest.fixture
def session(asan_firmware: Path):  # type: ignore[no-untyped-def]
    cat = load_catalogue()
    link = PtyLink(cat)
    proc = FirmwareProcess([str(asan_firmware), "--device", link.slave_path])
    try:
        yield Session(link, cat, alive=proc.alive)
    finally:
        proc.stop()
        link.close()


def test_the_firmware_accepts_exactly_the_documented_ranges(session: Session) -> None:
    wrong = []
    for p in param_table().values():
        for v in probes(p.range):
            ack = session.configure({p.name: v}, base=False, start=0)
            assert ack is not None, f"no CONFIG_ACK for {p.name} = {v}"
            refused = int(ack["result"]) == BAD_PARAM_VALUE and int(ack["bad_param_id"]) == p.id
            if refused == accepts(p.range, v) or (not refused and int(ack["result"]) != 0):
                wrong.append(f"{p.name} = {v}: documented {p.range}, CONFIG_ACK result {int(ack['result'])}")
    assert not wrong, "\n".join(wrong)


def test_an_unknown_parameter_id_is_refused_and_named(session: Session) -> None:
    ack = session.configure({999: 1.0}, base=False)
    assert ack is not None and int(ack["result"]) == BAD_PARAM_VALUE and int(ack["bad_param_id"]) == 999
    assert math.isfinite(float(ack["params_received"]))


FW_C = Path(__file__).resolve().parents[1] / "firmware" / "core"


def _c_number(expr: str) -> float:
    """A C constant expression of set_defaults: float and unsigned literals, and FW_NJ (the
    orthosis's 2: CONTROLLER_JOINTS's every-joint mask, (1u << FW_NJ) - 1u)."""
    py = re.sub(r"(\d)u\b", r"\1", re.sub(r"(\d)f\b", r"\1", expr))
    return float(eval(py, {"__builtins__": {}, "FW_NJ": 2}))


def firmware_defaults() -> dict[str, float]:
    """Each PARAM's default in the project's firmware: set_param's target, set_defaults' value."""
    src = (FW_C / "fw.c").read_text()
    body = src[src.index("static void set_defaults"):src.index("void fw_init")]
    values: dict[str, float] = {}
    for lhs, rhs in re.findall(r"p->([\w.\[\]]+) = ([^;]+);", body):
        for j in ("0", "1") if "[j]" in lhs else ("",):
            values[lhs.replace("[j]", f"[{j}]")] = _c_number(rhs)
    traj = (FW_C / "traj.c").read_text()
    for field, rhs in re.findall(r"tr->(steepness|shape) = ([^;]+);", traj):
        values[f"traj.{field}"] = _c_number(rhs)
    out = {}
    case = r"case PROTO_MSGS_PARAM_PARAM_ID_(\w+)_CHOICE:\s*(?:fw->|p->)([\w.\[\]]+) ="
    for name, lhs in re.findall(case, src):
        out[name.upper()] = values[lhs]
    # a global parameter that sets every joint: its loop's first element
    loop = (r"case PROTO_MSGS_PARAM_PARAM_ID_(\w+)_CHOICE:\s*for \(j = 0; j < FW_NJ; \+\+j\) \{\s*"
            r"p->([\w.]+)\[j\] =")
    for name, lhs in re.findall(loop, src):
        out[name.upper()] = values[f"{lhs}[0]"]
    # the per-joint parameters: the generated id table's kind, each joint of the orthosis
    kinds = dict(re.findall(r"case FW_JP_(\w+): p->([\w.]+\[j\][\w.]*) =", src))
    for jp in JOINT_PARAMS + EXTRA_JOINT_PARAMS:
        for j in (1, 2):
            out[jp.name(j)] = values[kinds[jp.kind].replace("[j]", f"[{j - 1}]")]
    return out


def test_the_documented_defaults_are_the_firmwares() -> None:
    """Both tables: the orthosis's, and the torque class's and extras' (set_param's cases of a
    device that has them are in fw.c too)."""
    fw = firmware_defaults()
    table = {**param_table(), **extra_param_table()}
    assert set(fw) == set(table)
    wrong = [f"{n}: docs {p.default:g}, firmware {fw[n]:g}" for n, p in table.items()
             if not math.isclose(p.default, fw[n], rel_tol=1e-5, abs_tol=1e-12)]
    assert not wrong, "\n".join(wrong)


def test_the_documented_protocol_version_is_the_catalogues() -> None:
    """docs/protocol.md (its title and the handshake's rule), docs/conformance.md, the catalogue
    (its DBC VERSION and PROTOCOL_VERSION), the project's firmware and the firmware written from the
    docs all name one protocol version, so that none can drift from the others."""
    from firmware_link.catalogue import DBC_PATH, PROTOCOL_VERSION

    root = Path(__file__).resolve().parents[1]
    doc = (root / "docs" / "protocol.md").read_text()
    found = {
        "docs/protocol.md title": re.search(r"^# The wire protocol \(version (\d+)\)", doc, re.M),
        "docs/protocol.md handshake": re.search(r"`IDENT\.protocol_version` must equal the rig's \((\d+)\)",
                                                doc),
        "docs/conformance.md": re.search(r"HELLO → IDENT with protocol (\d+)",
                                         (root / "docs" / "conformance.md").read_text()),
        "catalogue.dbc VERSION": re.search(r'^VERSION "orthosis-hil (\d+)"', DBC_PATH.read_text(), re.M),
        "firmware/core/fw_config.h": re.search(r"#define FW_PROTOCOL_VERSION (\d+)u",
                                               (root / "firmware" / "core" / "fw_config.h").read_text()),
        "tests/docsfw/docsfw.c": re.search(r"put_bits\(b, 0, 8, (\d+)\);\s*/\* protocol version",
                                           (root / "tests" / "docsfw" / "docsfw.c").read_text()),
    }
    missing = [k for k, m in found.items() if m is None]
    assert not missing, f"no protocol version found in {missing}"
    versions = {k: int(m.group(1)) for k, m in found.items() if m is not None}
    assert versions == dict.fromkeys(versions, PROTOCOL_VERSION), versions
