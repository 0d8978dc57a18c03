"""Session recording: a signal log (MCAP) and a browser scene recording (``.viser``).

A recording ``PATH`` (a directory) holds:

``signals.mcap``
    Every signal of the session as JSON messages in an MCAP file (the open robotics log
    format read by Foxglove, ``mcap`` CLIs and the ``mcap`` Python/C++/Go/Rust readers;
    no part of this project is needed to read it). Channels (topic -> JSON fields):
    ``/state`` (t, base_pos, base_quat_wxyz, base_lin_vel_world, base_ang_vel_base,
    q_legs, q_arm, qd_legs, qd_arm; legs LF RF LH RH x HAA HFE KFE, arm SH_ROT SH_FLE EL_FLE
    FA_ROT),
    ``/command`` (t, v_x, v_y, w_z, source), ``/target`` (t, ee_target_world, asked, ee_world),
    ``/wrench/predicted`` (t, horizons, wrench_base 5x6), ``/wrench/measured`` (t,
    wrench_base 6), ``/wrench/decoded`` (t, wrench_base 6: a student's decoded external
    wrench, null while no student drives), ``/mpc`` (t, solve_ms, status, ee_plan_world:
    the plan's end-effector path, (K+1) x 3 or empty), ``/event`` (t, kind, detail:
    policy and arm changes, pushes, resets); in compare mode the second robot's channels
    are the same under ``/twin`` (``/twin/state``, ``/twin/target``, ...), drawn
    ``meta.json``'s ``twin.offset_w`` aside. Why MCAP: it is self-describing (each
    channel carries its message's JSON schema, ``SCHEMAS``), indexed for seeking, and
    written in chunks, so a crash loses only the chunk in progress: we close a chunk
    every second, and ``read_signals`` reads a truncated file up to its last complete
    chunk. Log times are the wall clock at the recording's start plus the sim time
    since; ``lab.recording.foxglove`` adds the robot's frame transforms and 3-D scene
    for Foxglove.
``scene.viser``
    The 3-D scene as viser's scene serialization, played back by ``python app.py --replay
    PATH`` with a timeline (GUI panels are not part of it). It is drawn from the signal
    log (``lab.recording.reconstruct``) when the recording stops (button, Ctrl-C, normal exit);
    after a hard kill only the signal log remains, and ``--replay`` (or ``python -m
    lab.recording.reconstruct PATH``) draws it then. A log cut short by a kill has no summary
    or index; ``repair_signals`` (run by both) rewrites it from its complete chunks so that
    indexed MCAP readers open it.
``meta.json``
    Versions, arm configuration, policy, start time.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

ROBOT_TOPICS = (
    "/state",
    "/command",
    "/target",
    "/wrench/predicted",
    "/wrench/measured",
    "/wrench/decoded",
    "/mpc",
)
TWIN_PREFIX = "/twin"  # compare mode's second robot: its robot topics under this prefix
TOPICS = (*ROBOT_TOPICS, "/event", *(TWIN_PREFIX + t for t in ROBOT_TOPICS))


def _jsonable(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.floating | np.integer):
        return v.item()
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v


_NUM = {"type": "number"}
_NUMS = {"type": "array", "items": _NUM}


def _vec(n: int, what: str) -> dict:
    return {"type": "array", "items": _NUM, "minItems": n, "maxItems": n, "description": what}


def _obj(title: str, **props: dict) -> dict:
    """A JSON schema of an object whose every listed field is required (``t``: sim time)."""
    fields = {"t": {"type": "number", "description": "sim time (s)"}, **props}
    return {"title": title, "type": "object", "properties": fields, "required": list(fields)}


_WRENCH = "[F_x, F_y, F_z, T_x, T_y, T_z] on the base, base frame (N, Nm)"
SCHEMAS: dict[str, dict] = {
    "/state": _obj(
        "alma_lab.State",
        base_pos=_vec(3, "base position, world (m)"),
        base_quat_wxyz=_vec(4, "base orientation, world, w first"),
        base_lin_vel_world=_vec(3, "base linear velocity, world (m/s)"),
        base_ang_vel_base=_vec(3, "base angular velocity, base frame (rad/s)"),
        q_legs=_vec(12, "leg joints LF RF LH RH x HAA HFE KFE (rad)"),
        q_arm={**_NUMS, "description": "arm joints SH_ROT SH_FLE EL_FLE FA_ROT ... (rad)"},
        qd_legs=_vec(12, "leg joint velocities (rad/s)"),
        qd_arm={**_NUMS, "description": "arm joint velocities (rad/s)"},
    ),
    "/command": _obj(
        "alma_lab.Command",
        v_x={**_NUM, "description": "heading frame (m/s)"},
        v_y={**_NUM, "description": "heading frame (m/s)"},
        w_z={**_NUM, "description": "yaw rate (rad/s)"},
        source={"type": "string", "enum": ["mpc", "manual"]},
    ),
    "/target": _obj(
        "alma_lab.Target",
        ee_target_world=_vec(3, "the target the MPC tracks, world (m)"),
        asked={"type": ["array", "null"], "items": _NUM, "description": "the user's target"},
        ee_world=_vec(3, "the measured end-effector, world (m)"),
    ),
    "/wrench/predicted": _obj(
        "alma_lab.PredictedWrench",
        horizons={**_NUMS, "description": "lookahead of each row (s)"},
        wrench_base={"type": "array", "items": _vec(6, _WRENCH)},
    ),
    "/wrench/measured": _obj("alma_lab.MeasuredWrench", wrench_base=_vec(6, _WRENCH)),
    "/wrench/decoded": _obj(
        "alma_lab.DecodedWrench",
        wrench_base={"type": ["array", "null"], "items": _NUM, "description": _WRENCH},
    ),
    "/mpc": _obj(
        "alma_lab.Mpc",
        solve_ms={**_NUM, "description": "the tick's solve time (ms)"},
        status={"type": "string"},
        ee_plan_world={"type": "array", "items": _vec(3, "m"), "description": "plan's EE path"},
    ),
    "/event": _obj("alma_lab.Event", kind={"type": "string"}, detail={"type": "object"}),
}


def schema_of(topic: str) -> dict:
    """The JSON schema of ``topic`` (a ``/twin`` topic has its robot topic's)."""
    return SCHEMAS[topic[len(TWIN_PREFIX) :] if topic.startswith(TWIN_PREFIX + "/") else topic]


class SignalLog:
    """Append-only MCAP log of JSON messages; ``flush_every_s`` bounds what a crash loses.

    Each topic's channel carries its JSON schema (``SCHEMAS``). A message's log time is
    the wall clock ``start_unix_s`` (default: now) plus its sim time past ``t0``, so
    viewers show when it happened; the sim time stays in the message's ``t``."""

    def __init__(
        self,
        path: Path,
        flush_every_s: float = 1.0,
        start_unix_s: float | None = None,
        t0: float = 0.0,
    ):
        from mcap.writer import Writer

        self.path = Path(path)
        self._file = open(self.path, "wb")  # closed in close()
        self._writer = Writer(self._file, chunk_size=1 << 20)
        self._writer.start(profile="", library="alma-lab")
        self._channels = {}
        for t in TOPICS:
            sch = schema_of(t)
            sid = self._writer.register_schema(
                name=sch["title"], encoding="jsonschema", data=json.dumps(sch).encode()
            )
            self._channels[t] = self._writer.register_channel(
                topic=t, message_encoding="json", schema_id=sid
            )
        start = time.time() if start_unix_s is None else float(start_unix_s)
        self.offset_ns = round((start - float(t0)) * 1e9)  # log time - sim time
        self._flush_every = flush_every_s
        self._last_flush = time.monotonic()
        self._seq = 0
        self.closed = False

    def write(self, topic: str, t: float, **fields: Any) -> None:
        if self.closed:
            return
        if topic not in self._channels:
            raise ValueError(f"unknown topic {topic!r}; topics: {list(TOPICS)}")
        payload = json.dumps(_jsonable({"t": t, **fields}), allow_nan=False).encode()
        stamp = self.offset_ns + round(t * 1e9)
        self._writer.add_message(
            self._channels[topic], log_time=stamp, data=payload, publish_time=stamp,
            sequence=self._seq,
        )  # fmt: skip
        self._seq += 1
        if time.monotonic() - self._last_flush >= self._flush_every:
            self.flush()

    def flush(self) -> None:
        """Close the current chunk and write it to disk (a crash loses nothing before it)."""
        if not self.closed:
            self._writer.flush()
            self._file.flush()
            self._last_flush = time.monotonic()

    def close(self) -> None:
        if not self.closed:
            self._writer.finish()
            self._file.close()
            self.closed = True


def _records(stream, skip_magic: bool) -> Iterator:
    """MCAP records of ``stream`` until its end or the first that does not parse (a file
    cut short ends there)."""
    from mcap.stream_reader import StreamReader

    try:
        yield from StreamReader(stream, skip_magic=skip_magic).records
    except Exception:  # a truncated tail ends the stream
        return


def read_signals(path: Path) -> Iterator[tuple[str, dict]]:
    """(topic, message) pairs in log order, read chunk by chunk (the memory of one chunk);
    reads crash-truncated files up to the last complete chunk."""
    for topic, m, _ in read_stamped(path):
        yield topic, m


def read_stamped(path: Path) -> Iterator[tuple[str, dict, int]]:
    """``read_signals`` with each message's log time (ns)."""
    import io

    import zstandard
    from mcap.records import Channel, Chunk, Message

    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        for rec in _records(f, False):
            inner = [rec]
            if isinstance(rec, Chunk):
                raw = rec.data
                if rec.compression == "zstd":
                    raw = zstandard.ZstdDecompressor().decompress(
                        raw, max_output_size=rec.uncompressed_size
                    )
                elif rec.compression == "lz4":  # pragma: no cover - we write zstd
                    import lz4.frame

                    raw = lz4.frame.decompress(raw)
                inner = list(_records(io.BytesIO(raw), True))
            for r in inner:
                if isinstance(r, Channel):
                    channels[r.id] = r.topic
                elif isinstance(r, Message):
                    yield channels.get(r.channel_id, "?"), json.loads(r.data), r.log_time


def is_indexed(path: Path) -> bool:
    """True when ``path`` is a finished MCAP file: an indexed reader finds its summary."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            return make_reader(f).get_summary() is not None
    except Exception:  # a file cut short: no footer, or a summary that does not parse
        return False


def message_counts(path: Path) -> dict[str, int]:
    """Messages per topic of a finished (indexed) signal log, from its summary; {} when
    the file has none (a killed session before ``repair_signals``)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # a file cut short
        return {}
    if summary is None or summary.statistics is None:
        return {}
    counts = summary.statistics.channel_message_counts
    return {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}


def repair_signals(path: Path) -> int | None:
    """Rewrite a signal log that lacks its summary (a killed session) from what
    ``read_signals`` recovers, so that indexed MCAP readers open it; the original is kept
    as ``signals.mcap.broken``. Returns the number of messages recovered, or None when the
    file was already finished (nothing is touched)."""
    path = Path(path)
    if is_indexed(path):
        return None
    tmp = path.with_name(path.name + ".tmp")
    log, count = None, 0
    try:
        for topic, m, stamp in read_stamped(path):  # streamed: one chunk in memory at a time
            count += 1
            if log is None:  # the first message sets the clock: log times are kept
                log = SignalLog(tmp, start_unix_s=stamp * 1e-9, t0=float(m["t"]))
            if topic in log._channels:
                fields = {k: v for k, v in m.items() if k != "t"}
                log.write(topic, float(m["t"]), **fields)
    finally:
        (log or SignalLog(tmp)).close()
    path.replace(path.with_name(path.name + ".broken"))
    tmp.replace(path)
    return count
