"""ctypes view of the firmware core (firmware/build/host/libfwcore.so) for back-to-back tests.

The structures mirror the C headers field for field (floats and ints only,
so no padding questions); a size check against the C sizeof guards them.
"""

from __future__ import annotations

import ctypes
import os
import subprocess
import tempfile
from pathlib import Path

from firmware_link.framing import encode_frame
from rig.processes import build_firmware

F2 = ctypes.c_float * 2


class CtlIn(ctypes.Structure):
    _fields_ = [("q", F2), ("dq", F2), ("qd", F2), ("dqd", F2), ("ddqd", F2), ("ddelta", F2),
                ("f_hat", F2), ("w", ctypes.c_float), ("dt", ctypes.c_float)]


class CtlOut(ctypes.Structure):
    _fields_ = [("tau", F2), ("s", F2), ("k_a", F2), ("k_b", F2)]


class Model(ctypes.Structure):
    _fields_ = [("m", F2), ("g1a", ctypes.c_float), ("g1b", ctypes.c_float), ("fric_b", F2),
                ("fric_c", F2)]


class SmcParams(ctypes.Structure):
    _fields_ = [("k", F2), ("h", F2)]


class AsmcParams(ctypes.Structure):
    _fields_ = [("h", F2), ("ktr0", F2), ("kc0", F2), ("k_plus", ctypes.c_float), ("mu", ctypes.c_float),
                ("adapt_m", F2), ("gamma0", ctypes.c_float), ("gamma1", ctypes.c_float),
                ("alpha", ctypes.c_float), ("lam", ctypes.c_float), ("eps", ctypes.c_float),
                ("eps_s", ctypes.c_float), ("ratio_tau", ctypes.c_float), ("yield_", ctypes.c_int)]


class AsmcState(ctypes.Structure):
    _fields_ = [("ktr", F2), ("kc", F2), ("rho", F2), ("init", ctypes.c_int)]


class FsmcParams(ctypes.Structure):
    _fields_ = [("kp", F2), ("ki", F2), ("kd", F2), ("eps_hat", F2), ("deps_max", F2), ("delta", F2),
                ("s_scale", F2), ("ds_scale", F2)]


class FsmcState(ctypes.Structure):
    _fields_ = [("integral", F2), ("s_prev", F2), ("init", ctypes.c_int)]


class PidGains(ctypes.Structure):
    _fields_ = [("kp", F2), ("ki", F2), ("kd", F2)]


class PidState(ctypes.Structure):
    _fields_ = [("integral", F2)]


class Sta(ctypes.Structure):
    _fields_ = [("z0", ctypes.c_float), ("z1", ctypes.c_float), ("init", ctypes.c_int)]


class ImpParams(ctypes.Structure):
    _fields_ = [("r", ctypes.c_float), ("b", ctypes.c_float), ("c", ctypes.c_float),
                ("k_r", ctypes.c_float), ("k_y", ctypes.c_float), ("yield_", ctypes.c_int),
                ("enable", ctypes.c_int)]


class ImpState(ctypes.Structure):
    _fields_ = [("qd", F2), ("dqd", F2), ("ddqd", F2), ("init", ctypes.c_int)]


class Momentum(ctypes.Structure):
    _fields_ = [("integral", F2), ("p0", F2), ("r", F2), ("init", ctypes.c_int)]


def load() -> ctypes.CDLL:
    lib = ctypes.CDLL(str(Path(build_firmware("host")).parent / "libfwcore.so"))
    ptr = ctypes.POINTER
    sig = {
        "ctl_smc_step": (None, [ptr(SmcParams), ptr(CtlIn), ptr(CtlOut)]),
        "ctl_asmc_step": (None, [ptr(AsmcParams), ptr(Model), ptr(AsmcState), ptr(CtlIn), ptr(CtlOut)]),
        "ctl_fsmc_step": (None, [ptr(FsmcParams), ptr(Model), ptr(FsmcState), ptr(CtlIn), ptr(CtlOut)]),
        "ctl_pid_step": (None, [ptr(PidGains), ptr(PidState), F2, F2, ctypes.c_float, ctypes.c_float, F2]),
        "sta_step": (ctypes.c_float, [ptr(Sta), ctypes.c_float, ctypes.c_float, ctypes.c_float]),
        "imp_weight": (ctypes.c_float, [ptr(ImpParams), F2]),
        "imp_shape": (None, [ptr(ImpParams), ptr(ImpState), ctypes.c_float, F2, F2, F2, F2, F2,
                             ctypes.c_float]),
        "est_momentum_step": (None, [ptr(Momentum), ptr(Model), ctypes.c_float, F2, F2, F2, ctypes.c_float]),
        "fuzzy_deps": (ctypes.c_float, [ctypes.c_float, ctypes.c_float]),
        "model_gravity": (None, [ptr(Model), F2, F2]),
    }
    for name, (res, args) in sig.items():
        fn = getattr(lib, name)
        fn.restype = res
        fn.argtypes = args
    return lib


def f2(a: list[float] | tuple[float, float]) -> ctypes.Array[ctypes.c_float]:
    return F2(float(a[0]), float(a[1]))


class Waypoint(ctypes.Structure):
    _fields_ = [("t", ctypes.c_float), ("q", F2)]


class Traj(ctypes.Structure):
    _fields_ = [("wp", Waypoint * 64), ("n", ctypes.c_uint8), ("steepness", ctypes.c_float),
                ("shape", ctypes.c_int)]


class TrajSample(ctypes.Structure):
    _fields_ = [("q", F2), ("dq", F2), ("ddq", F2)]


def load_traj(lib: ctypes.CDLL) -> None:
    lib.traj_eval.restype = None
    lib.traj_eval.argtypes = [ctypes.POINTER(Traj), ctypes.c_float, ctypes.POINTER(TrajSample)]


class KfParams(ctypes.Structure):
    _fields_ = [("a", ctypes.c_float), ("c", ctypes.c_float), ("d", ctypes.c_float), ("b0", ctypes.c_float),
                ("b1", ctypes.c_float), ("q", ctypes.c_float * 6), ("r", ctypes.c_float)]


class Kf(ctypes.Structure):
    _fields_ = [("x", ctypes.c_float * 3), ("p", ctypes.c_float * 6), ("u", ctypes.c_float),
                ("nis", ctypes.c_float), ("init", ctypes.c_int)]


def load_kf(lib: ctypes.CDLL) -> None:
    lib.est_kf_params.restype = None
    lib.est_kf_params.argtypes = [ctypes.POINTER(KfParams)] + [ctypes.c_float] * 5
    lib.est_kf_step.restype = None
    lib.est_kf_step.argtypes = [ctypes.POINTER(Kf), ctypes.POINTER(KfParams), ctypes.c_float]


# -- the serial frame decoder (core/frame.h) ------------------------------------------

#: frame.h's FRAME_MAX_ENCODED (tests/test_framing_stream.py checks the header says so)
FRAME_MAX_ENCODED = 22
ON_MESSAGE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_uint16, ctypes.POINTER(ctypes.c_uint8),
                              ctypes.c_size_t)
ON_ERROR = ctypes.CFUNCTYPE(None, ctypes.c_void_p)


class FrameDecoderT(ctypes.Structure):
    """frame_decoder_t, field for field (ctypes lays it out by the platform's C ABI)."""

    _fields_ = [("buf", ctypes.c_uint8 * FRAME_MAX_ENCODED), ("n", ctypes.c_size_t),
                ("overflow", ctypes.c_int), ("on_message", ON_MESSAGE), ("on_error", ON_ERROR),
                ("ctx", ctypes.c_void_p), ("frames", ctypes.c_uint32), ("errors", ctypes.c_uint32)]


def frame_decoder_type(max_encoded: int) -> type[ctypes.Structure]:
    """frame_decoder_t of a core whose FRAME_MAX_ENCODED is ``max_encoded`` (a device whose
    generated header raises FRAME_MAX_PAYLOAD to 32: 38)."""
    fields = [(f[0], ctypes.c_uint8 * max_encoded if f[0] == "buf" else f[1]) for f in FrameDecoderT._fields_]
    return type(f"FrameDecoderT{max_encoded}", (ctypes.Structure,), {"_fields_": fields})


def frame_max_encoded(core: Path) -> int:
    """FRAME_MAX_ENCODED of a core folder (core/frame.h: 1 + payload + 2 + 2 + 1), from its
    generated header's FRAME_MAX_PAYLOAD (16 when it sets none)."""
    import re

    m = re.search(r"#define FRAME_MAX_PAYLOAD (\d+)u", (core / "gen" / "fw_joints.h").read_text())
    return 6 + (int(m.group(1)) if m else 16)


class CFrameDecoder:
    """The firmware's stream decoder behind the Python FrameDecoder's interface: ``feed``
    returns the messages in stream order, ``(-1, b"")`` where a bad frame was counted
    (the C decoder hands on every frame whose CRC holds, whatever its id or length)."""

    def __init__(self, lib: ctypes.CDLL, max_encoded: int = FRAME_MAX_ENCODED) -> None:
        decoder_t = FrameDecoderT if max_encoded == FRAME_MAX_ENCODED else frame_decoder_type(max_encoded)
        lib.frame_decoder_init.restype = None
        lib.frame_decoder_init.argtypes = [ctypes.POINTER(decoder_t), ON_MESSAGE, ON_ERROR,
                                           ctypes.c_void_p]
        lib.frame_decoder_feed.restype = None
        lib.frame_decoder_feed.argtypes = [ctypes.POINTER(decoder_t), ctypes.c_char_p, ctypes.c_size_t]
        self._lib = lib
        self._out: list[tuple[int, bytes]] = []
        # the callbacks must live as long as the decoder
        self._on_message = ON_MESSAGE(self._message)
        self._on_error = ON_ERROR(self._error)
        self.d = decoder_t()
        lib.frame_decoder_init(ctypes.byref(self.d), self._on_message, self._on_error, None)

    def _message(self, ctx: int | None, msg_id: int, payload: ctypes._Pointer[ctypes.c_uint8],
                 n: int) -> None:
        self._out.append((msg_id, ctypes.string_at(payload, n)))

    def _error(self, ctx: int | None) -> None:
        self._out.append((-1, b""))

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        self._lib.frame_decoder_feed(ctypes.byref(self.d), data, len(data))
        out, self._out = self._out, []
        return out

    @property
    def frames(self) -> int:
        return int(self.d.frames)

    @property
    def errors(self) -> int:
        return int(self.d.errors)


# -- the whole firmware core (core/fw.h), fed frames as the host port feeds it ------------

_FW_SIZEOF: dict[Path, int] = {}
CORE_DIR = Path(__file__).resolve().parents[1] / "firmware" / "core"


def fw_sizeof(core: Path = CORE_DIR) -> int:
    """sizeof(fw_t), from a three-line probe built with the firmware's compiler (the struct
    holds every controller's state; mirroring it field by field would rot). ``core``: the
    core's folder (the orthosis's, or a device's generated tree: ``nj_core``)."""
    if core not in _FW_SIZEOF:
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp) / "probe.c"
            src.write_text('#include <stdio.h>\n#include "fw.h"\n'
                           'int main(void) { printf("%zu", sizeof(fw_t)); return 0; }\n')
            exe = Path(tmp) / "probe"
            subprocess.run([os.environ.get("CC", "cc"), "-std=c99", "-I", str(core), "-o", str(exe),
                            str(src)], check=True, capture_output=True)
            _FW_SIZEOF[core] = int(subprocess.run([str(exe)], check=True, capture_output=True,
                                                  text=True).stdout)
    return _FW_SIZEOF[core]


FIRMWARE_DIR = CORE_DIR.parent


def build_nj(n_joints: int, variant: str = "host") -> Path:
    """``make -C firmware NJ=n VARIANT=variant``: the build folder of a device of ``n_joints``
    joints (its orthosis, echo and libfwcore.so; its generated source tree in ``src``)."""
    res = subprocess.run(["make", "-C", str(FIRMWARE_DIR), f"NJ={n_joints}", f"VARIANT={variant}", "-s",
                          "-j2"],
                         capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    return FIRMWARE_DIR / "build" / f"{variant}-nj{n_joints}"


def nj_core(build: Path) -> Path:
    """The core folder of an NJ build (build_nj)."""
    return build / "src" / "core"


SEND = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_uint16, ctypes.POINTER(ctypes.c_uint8),
                        ctypes.c_size_t)


class FwIo(ctypes.Structure):
    _fields_ = [("ctx", ctypes.c_void_p), ("send", SEND)]


class Firmware:
    """One fw_t driven through ctypes: ``feed`` bytes go through the C frame decoder into
    fw_on_message / fw_on_bad_frame (port/host/main.c's path); ``sent`` collects what the
    firmware sends, ``(id, payload)``."""

    def __init__(self, lib: ctypes.CDLL, core: Path = CORE_DIR) -> None:
        ptr = ctypes.c_void_p
        lib.fw_init.restype = None
        lib.fw_init.argtypes = [ptr, ctypes.POINTER(FwIo)]
        lib.fw_on_message.restype = ctypes.c_int
        lib.fw_on_message.argtypes = [ptr, ctypes.c_uint16, ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint32]
        lib.fw_on_bad_frame.restype = None
        lib.fw_on_bad_frame.argtypes = [ptr]
        lib.fw_poll.restype = None
        lib.fw_poll.argtypes = [ptr, ctypes.c_uint32]
        self._lib = lib
        self.mem = ctypes.create_string_buffer(fw_sizeof(core))
        self.sent: list[tuple[int, bytes]] = []
        self._send = SEND(self._on_send)
        self._io = FwIo(None, self._send)  # fw_t keeps a pointer to it
        lib.fw_init(self.mem, ctypes.byref(self._io))
        self.decoder = CFrameDecoder(lib, frame_max_encoded(core))
        self.now_us = 0

    def _on_send(self, ctx: int | None, msg_id: int, payload: ctypes._Pointer[ctypes.c_uint8],
                 n: int) -> int:
        self.sent.append((msg_id, ctypes.string_at(payload, n)))
        return 0

    def feed(self, data: bytes) -> None:
        for msg_id, payload in self.decoder.feed(data):
            if msg_id < 0:
                self._lib.fw_on_bad_frame(self.mem)
            else:
                self._lib.fw_on_message(self.mem, msg_id, payload, len(payload), self.now_us)

    def poll(self, now_us: int) -> None:
        self.now_us = now_us
        self._lib.fw_poll(self.mem, now_us)


# -- sizeof check: every structure above against the C compiler's sizeof ---------------------

#: ctypes structure -> (C type, header in firmware/core)
C_TYPES: dict[type[ctypes.Structure], tuple[str, str]] = {
    CtlIn: ("ctl_in_t", "ctl.h"), CtlOut: ("ctl_out_t", "ctl.h"), Model: ("model_t", "model.h"),
    SmcParams: ("ctl_smc_params_t", "ctl_smc.h"), AsmcParams: ("ctl_asmc_params_t", "ctl_asmc.h"),
    AsmcState: ("ctl_asmc_state_t", "ctl_asmc.h"), FsmcParams: ("ctl_fsmc_params_t", "ctl_fsmc.h"),
    FsmcState: ("ctl_fsmc_state_t", "ctl_fsmc.h"), PidGains: ("ctl_pid_gains_t", "ctl_pid.h"),
    PidState: ("ctl_pid_state_t", "ctl_pid.h"), Sta: ("sta_t", "diff_sta.h"),
    ImpParams: ("imp_params_t", "impedance.h"), ImpState: ("imp_state_t", "impedance.h"),
    Momentum: ("est_momentum_t", "est_momentum.h"), Waypoint: ("traj_waypoint_t", "traj.h"),
    Traj: ("traj_t", "traj.h"), TrajSample: ("traj_sample_t", "traj.h"),
    KfParams: ("est_kf_params_t", "est_kf.h"), Kf: ("est_kf_t", "est_kf.h"),
}


def struct_sizes() -> dict[str, tuple[int, int]]:
    """C type -> (ctypes.sizeof, the C compiler's sizeof), from a program built against the headers."""
    import shutil
    import subprocess
    import tempfile

    core = Path(__file__).resolve().parents[1] / "firmware" / "core"
    cc = shutil.which("cc") or shutil.which("gcc")
    assert cc, "no C compiler (cc) for the sizeof check"
    headers = sorted({h for _, h in C_TYPES.values()})
    src = "".join(f'#include "{h}"\n' for h in headers) + "#include <stdio.h>\nint main(void) {\n"
    src += "".join(f'    printf("{t} %zu\\n", sizeof({t}));\n' for t, _ in C_TYPES.values())
    src += "    return 0;\n}\n"
    with tempfile.TemporaryDirectory() as tmp:
        c_file, exe = Path(tmp) / "sizes.c", Path(tmp) / "sizes"
        c_file.write_text(src)
        subprocess.run([cc, "-std=c99", "-I", str(core), "-o", str(exe), str(c_file)], check=True)
        out = subprocess.run([str(exe)], check=True, capture_output=True, text=True).stdout
    c_sizes = dict(line.split() for line in out.splitlines())
    return {t: (ctypes.sizeof(cls), int(c_sizes[t])) for cls, (t, _) in C_TYPES.items()}


def build_device(spec: object, variant: str = "host") -> Path:
    """``make -C firmware <spec.make_args()> VARIANT=variant`` for a
    firmware_link.devicecat.DeviceSpec: its build folder, build/<variant>-<spec.tag>."""
    res = subprocess.run(["make", "-C", str(FIRMWARE_DIR), *spec.make_args(),  # type: ignore[attr-defined]
                          f"VARIANT={variant}", "-s", "-j2"], capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    from rig.processes import build_dir

    return FIRMWARE_DIR / "build" / build_dir(variant, spec).name  # the default profile's: build/<variant>


class DeviceCore:
    """A device's firmware core through ctypes (its build_device library), fed framed messages
    of its catalogue: ``send`` one message and get back what the core sent, ``configure`` the
    handshake with the given PARAMs."""

    def __init__(self, spec: object, telemetry_level: int = 0) -> None:
        from firmware_link.catalogue import catalogue_for

        build = build_device(spec)
        self.spec = spec
        self.cat = catalogue_for(spec)  # type: ignore[arg-type]
        # the orthosis's own build (a plain 2-joint spec) has its core in the repository
        core = CORE_DIR if build == FIRMWARE_DIR / "build" / "host" else nj_core(build)
        self.fw = Firmware(ctypes.CDLL(str(build / "libfwcore.so")), core)
        self.telemetry_level = telemetry_level

    def send(self, name: str, values: dict[str, float]) -> list[tuple[str, dict[str, float]]]:
        self.fw.sent.clear()
        self.fw.feed(encode_frame(self.cat[name].frame_id, self.cat.encode_physical(name, values)))
        return [(self.cat.by_id[i].name, self.cat.decode_physical(i, p)) for i, p in self.fw.sent]

    def configure(self, params: dict[str, float], controller: str = "PID") -> dict[str, float]:
        ids = self.cat.choices("PARAM", "param_id")
        (ident,) = self.send("HELLO", {"protocol_version": 2, "tick_rate_hz": 1000, "pacing": 0})
        assert ident[0] == "IDENT"
        for name, value in params.items():
            assert self.send("PARAM", {"param_id": ids[name], "value": value}) == []
        (ack,) = self.send("CONFIG", {"controller": self.cat.choices("CONFIG", "controller")[controller],
                                      "control_period_ticks": 1, "link_timeout_ms": 50,
                                      "bad_frame_limit": 10, "n_waypoints": 0, "n_params": len(params),
                                      "start": 1, "telemetry_level": self.telemetry_level})
        assert ack[0] == "CONFIG_ACK"
        return ack[1]
