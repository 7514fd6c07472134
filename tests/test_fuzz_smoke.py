"""A short libFuzzer run of both harnesses (firmware/fuzz/), where clang is present, for the
orthosis and for a device of another joint count and hardware class (the exoskeleton: 7 torque
joints, the F/T sensor, the dead-man button; ``make -C firmware fuzz NJ=7 DRIVES=ttttttt FT=1
DEADMAN=1`` builds its harnesses into build/fuzz-nj7-ttttttt-ft-dm).

The long campaign (10^7 executions each) is ``make -C firmware fuzz-run``; this smoke run
(10^5 each, fixed seed, a fresh corpus) keeps the harnesses building and shows that
today's decoder and input path survive a first pass of ASan + UBSan + the protocol checks.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from firmware_link.devicecat import DeviceSpec

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"
RUNS = 100_000
#: the devices whose harnesses are built: the default build, and the exoskeleton's
DEVICES = {"orthosis": None, "exoskeleton": DeviceSpec(7, ("torque",) * 7, True, True)}


@pytest.fixture(scope="module", params=list(DEVICES))
def harnesses(request: pytest.FixtureRequest) -> tuple[Path, DeviceSpec | None]:
    if shutil.which("clang") is None:
        pytest.skip("clang is not installed (apt-get install clang): the libFuzzer smoke run needs it")
    spec = DEVICES[request.param]
    args = [] if spec is None else spec.make_args()
    res = subprocess.run(["make", "-s", "-C", str(FIRMWARE), "fuzz", *args], capture_output=True, text=True,
                         check=False)
    if res.returncode != 0 and "libclang_rt.fuzzer" in res.stderr:
        pytest.skip("clang has no libFuzzer runtime (apt-get install libclang-rt-dev)")
    assert res.returncode == 0, res.stderr[-2000:]
    return FIRMWARE / "build" / ("fuzz" if spec is None else f"fuzz-{spec.tag}"), spec


@pytest.mark.parametrize(("name", "max_len"), [("frame", 256), ("fw", 128)])
def test_fuzz_smoke(harnesses: tuple[Path, DeviceSpec | None], tmp_path: Path, name: str,
                    max_len: int) -> None:
    folder, spec = harnesses
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    if spec is not None and name == "fw":
        max_len = 192  # the exoskeleton's SENSOR record takes 23 input bytes, not 6 (firmware/fuzz/README.md)
    res = subprocess.run([str(folder / f"fuzz_{name}"), f"-runs={RUNS}", "-seed=1", f"-max_len={max_len}",
                          "-print_final_stats=1", f"-artifact_prefix={tmp_path}/", str(corpus)],
                         capture_output=True, text=True, check=False, timeout=300)
    crashes = sorted(p.name for p in tmp_path.iterdir() if p.name != "corpus")
    assert res.returncode == 0 and not crashes, (crashes, res.stderr[-3000:])
    m = re.search(r"stat::number_of_executed_units: (\d+)", res.stderr)
    assert m is not None and int(m.group(1)) >= RUNS, res.stderr[-1000:]


def test_the_harness_checks_the_device_s_own_command(tmp_path: Path) -> None:
    """The harness's view of the device is generated with it (core/gen/fw_fuzz.h): the defined
    fault bits and every joint's fields of SENSOR and COMMAND, the dead-man's and the F/T's too."""
    from firmware_link.codegen import sources
    from firmware_link.devicecat import fault_names

    exo = DEVICES["exoskeleton"]
    assert exo is not None
    h = sources(exo)["fw_fuzz.h"]
    assert f"#define FW_FUZZ_DEFINED_FAULTS {hex((1 << len(fault_names(exo))) - 1)}u" in h
    for f in ("s->adc_pot7 = pot[6];", "s->adc_tz = ft[5];", "s->deadman = (uint8_t)(deadman & 1u);",
              "c->enable7"):
        assert f in h, f
    assert "s->adc_cur" not in h and "c->duty" not in h  # torque joints: no current sensor, no duty
    two = sources(2)["fw_fuzz.h"]
    assert "#define FW_FUZZ_DEFINED_FAULTS 0xfffu" in two and "c->duty2 > 10000" in two
    assert two == (FIRMWARE / "core" / "gen" / "fw_fuzz.h").read_text()
