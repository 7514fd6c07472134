"""The run log: one MCAP file per run (docs/log-format.md).

Why MCAP: robotics viewers (Foxglove) open it directly; it is append-only,
so a file cut short by a crash is still readable up to its last complete
chunk (``read_log`` stops cleanly at the cut). Each tick is one message on
``/tick`` in ROS 1 encoding: the schema is plain fixed-size fields, so the
bytes are a packed little-endian struct that numpy reads back in one call.
Log times are simulated nanoseconds; nothing from the wall clock is written,
so lockstep runs with the same seed give byte-identical files.

``/meta`` (JSON, once) holds the scenario text, seed and firmware identity;
``/event`` (JSON) records run events (start, safe-state changes, the end).
"""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

#: (name, ROS 1 type, count) of every per-tick field, in wire order
TICK_FIELDS: list[tuple[str, str, int]] = [
    ("tick", "uint32", 1),
    ("t", "float64", 1),          # s, simulated
    ("q", "float64", 2),          # rad, ground truth
    ("dq", "float64", 2),         # rad/s
    ("q_ref", "float64", 2),      # rad, the rig's planner (reference for metrics)
    ("tau_motor", "float64", 2),  # N.m, motor torque applied over this tick
    ("tau_ext", "float64", 2),    # N.m, fixtures' J^T f
    ("tau_friction", "float64", 2),  # N.m, gearbox Coulomb friction reaction
    ("ee", "float64", 3),         # m, head phantom centre
    ("current", "float64", 2),    # A, true motor current at the sample
    ("voltage", "float64", 2),    # V, bridge terminal voltage
    ("adc", "uint16", 4),         # counts sent to the firmware: pot1, pot2, cur1, cur2
    ("sensor_sent", "uint8", 1),  # 1 if SENSOR went out this tick, 0 if suppressed
    ("diag", "uint8", 1),         # SENSOR.status bits
    ("duty", "float64", 2),       # duty applied over this tick
    ("enable", "uint8", 2),
    ("cmd_tick", "int32", 1),     # tick whose command is applied (-1: none yet)
    ("fw_state", "uint8", 1),     # COMMAND.state of that command
    ("fw_faults", "uint16", 1),
    ("q_d", "float64", 2),        # rad, firmware telemetry (TELEM_REF)
    ("tau_cmd", "float64", 2),    # N.m, TELEM_CTRL
    ("s", "float64", 2),          # TELEM_CTRL s1, s2
    ("w", "float64", 1),          # TELEM_IMP: weighting (seed-1 eq. 6); 1 without telemetry level 1
    ("f_hat", "float64", 2),      # N.m, TELEM_IMP: the firmware's interaction-torque estimate
    ("k_a", "float64", 2),        # TELEM_GAIN: K_tr (ASMC) or epsilon (FSMC)
    ("k_b", "float64", 2),        # TELEM_GAIN: K_c (ASMC) or delta epsilon (FSMC)
    ("est_tau", "float64", 2),    # N.m, the rig's online Kalman estimate of the interaction torque
    ("est_sigma", "float64", 2),  # N.m, its standard deviation
    ("fw_bad_frames", "uint16", 1),
    ("link_tx_frames", "uint32", 1),
    ("link_rx_frames", "uint32", 1),
    ("link_bad_frames", "uint32", 1),
    ("link_drops", "uint32", 1),
]

_STRUCT_CODE = {"uint8": "B", "uint16": "H", "uint32": "I", "int32": "i", "float64": "d"}
_NP_CODE = {"uint8": "u1", "uint16": "<u2", "uint32": "<u4", "int32": "<i4", "float64": "<f8"}

TICK_STRUCT = struct.Struct("<" + "".join(f"{n}{_STRUCT_CODE[t]}" for _, t, n in TICK_FIELDS))
TICK_DTYPE = np.dtype([(name, _NP_CODE[t], (n,)) if n > 1 else (name, _NP_CODE[t])
                       for name, t, n in TICK_FIELDS])
assert TICK_DTYPE.itemsize == TICK_STRUCT.size

TICK_SCHEMA = "\n".join(f"{t}[{n}] {name}" if n > 1 else f"{t} {name}"
                        for name, t, n in TICK_FIELDS).encode()


class Recorder:
    """Streams ticks to an MCAP file.

    ``chunk_size`` bounds what a crash of the rig itself can lose (the
    chunk being filled: 64 KiB is about 200 ticks); on every other path
    (firmware crash, Ctrl-C, exceptions) ``close`` writes the rest.
    """

    def __init__(self, path: Path, meta: dict[str, Any], chunk_size: int = 64 * 1024) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO = open(path, "wb")  # noqa: SIM115 - closed in close()
        w = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.LZ4)
        w.start(profile="", library="orthosis-hil rig")
        sid = w.register_schema(name="orthosis_hil/Tick", encoding="ros1msg", data=TICK_SCHEMA)
        self._tick_ch = w.register_channel(topic="/tick", message_encoding="ros1", schema_id=sid)
        jid = w.register_schema(name="json", encoding="jsonschema", data=b"{}")
        self._meta_ch = w.register_channel(topic="/meta", message_encoding="json", schema_id=jid)
        self._event_ch = w.register_channel(topic="/event", message_encoding="json", schema_id=jid)
        self._w = w
        self._pack = TICK_STRUCT.pack
        self._add = w.add_message
        self.ticks = 0
        self._json(self._meta_ch, 0, meta)

    def _json(self, channel: int, t_ns: int, obj: dict[str, Any]) -> None:
        data = json.dumps(obj, sort_keys=True).encode()
        self._add(channel_id=channel, log_time=t_ns, publish_time=t_ns, data=data)

    def tick(self, t_ns: int, values: tuple[Any, ...]) -> None:
        """One tick: ``values`` flat in TICK_FIELDS order."""
        self._add(self._tick_ch, t_ns, self._pack(*values), t_ns, self.ticks)
        self.ticks += 1

    def event(self, t_ns: int, kind: str, **fields: Any) -> None:
        self._json(self._event_ch, t_ns, {"event": kind, **fields})

    def close(self) -> None:
        if self._f.closed:
            return
        try:
            self._w.finish()  # type: ignore[no-untyped-call]
        finally:
            self._f.close()


class Log:
    """A run log read back: ``ticks`` is a numpy structured array (TICK_DTYPE)."""

    def __init__(self, meta: dict[str, Any], ticks: np.ndarray, events: list[dict[str, Any]],
                 complete: bool) -> None:
        self.meta = meta
        self.ticks = ticks
        self.events = events
        #: False when the file was cut short (the rig itself crashed)
        self.complete = complete

    def __getitem__(self, name: str) -> np.ndarray:
        return self.ticks[name]

    def __len__(self) -> int:
        return len(self.ticks)


def read_log(path: str | Path) -> Log:
    """Read a log, also one cut short: everything up to the cut comes back."""
    data = Path(path).read_bytes()
    chunks: list[bytes] = []
    meta: dict[str, Any] = {}
    events: list[dict[str, Any]] = []
    complete = True
    try:
        for _schema, channel, msg in NonSeekingReader(io.BytesIO(data)).iter_messages(log_time_order=False):
            if channel.topic == "/tick":
                chunks.append(msg.data)
            elif channel.topic == "/meta":
                meta = json.loads(msg.data)
            elif channel.topic == "/event":
                events.append(json.loads(msg.data))
    except (McapError, EOFError, struct.error):
        complete = False
    ticks = np.frombuffer(b"".join(chunks), dtype=TICK_DTYPE)
    return Log(meta, ticks, events, complete)
