"""The MCAP flight log (docs/flightlog.md): a non-blocking writer and a tolerant reader.

The 100 Hz loop calls :meth:`FlightLogWriter.log`, which encodes the message (JSON) and puts it
into a bounded queue without waiting; a full queue drops the message and counts it. A writer
thread puts messages into MCAP chunks and closes a chunk at least every ``flush_interval_s``
(0.5 s), so a ``kill -9`` loses at most about that much. :func:`read_flight_log` reads a file
whose tail was cut off by such a kill.
"""
from __future__ import annotations

import datetime as _dt
import json
import logging
import queue
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

log = logging.getLogger(__name__)


def _num() -> dict:
    return {"type": ["number", "null"]}


def _vec(n: int) -> dict:
    return {"type": "array", "items": _num(), "minItems": n, "maxItems": n}


def _str() -> dict:
    return {"type": "string"}


_LINK = {"type": "object", "properties": {
    "state": _str(), "rx": _num(), "tx": _num(), "errors": _num(), "reconnects": _num()}}

#: topic -> the properties of its JSON Schema (every message also has ``t_s``).
CHANNELS: dict[str, dict[str, Any]] = {
    "/state": {"pos_enu_m": _vec(3), "vel_enu_m_s": _vec(3), "quat_wxyz": _vec(4),
               "rate_flu_rad_s": _vec(3)},
    "/reference": {"pos_enu_m": _vec(3), "vel_enu_m_s": _vec(3), "quat_wxyz": _vec(4),
                   "rate_flu_rad_s": _vec(3), "thrusts_n": _vec(4)},
    "/commands": {"mode": {"enum": ["motors", "rates"]}, "motor_cmd": _vec(4),
                  "rate_flu_rad_s": _vec(3), "thrust_norm": _num()},
    "/thrusts": {"thrusts_n": _vec(4)},
    "/size": {"size_m": _num(), "target_m": _num(), "predicted_m": _num(), "age_s": _num()},
    "/solver": {"controller": _str(), "status": _str(), "solve_ms": _num(), "step_ms": _num(),
                "period_ms": _num(), "latency_ms": _num(), "predicted": {"type": "boolean"},
                "deadline_misses": _num()},
    "/links": {"mavlink": _LINK, "servo": _LINK, "zenoh": _LINK},
    "/events": {"kind": _str(), "message": _str(), "data": {"type": "object"}},
    "/payload": {"attached": {"type": "boolean"}, "mass_kg": _num(),
                 "mass_estimate_kg": _num(), "cog_m": _vec(3)},
    "/mission": {"mission_id": {"type": ["string", "null"]}, "state": _str(),
                 "step_index": _num(), "step_name": _str(), "progress_frac": _num()},
    "/mission_status": {"mission_id": {"type": ["string", "null"]}, "state": _str(), "step_index": _num(),
                        "step_name": _str(), "progress_frac": _num()},
    "/tracking": {"error_m": _num(), "error_enu_m": _vec(3)},
    "/limits": {"thrust_max_n": _num(), "size_min_m": _num(), "size_max_m": _num()},
}

#: topic -> Foxglove well-known schema (JSON Schema encoding; onboard/interface/foxglove.py).
#: The 3D scene of the flight (onboard/service/scene_log.py); these messages carry no ``t_s``.
FOXGLOVE_CHANNELS: dict[str, str] = {
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",   # the vehicle as it is, the reference path ahead
    "/path": "foxglove.SceneUpdate",    # the path flown
    "/world": "foxglove.SceneUpdate",   # the mission's geometry; the sim world (the HIL rig)
    "/log": "foxglove.Log",             # events
}


def json_schema(topic: str, properties: dict[str, Any]) -> bytes:
    return json.dumps({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": topic, "type": "object",
        "properties": {"t_s": {"type": "number", "description": "service monotonic clock, s"},
                       **properties},
        "required": ["t_s"],
    }).encode()


def default_log_path(directory: str | Path = "logs") -> Path:
    stamp = _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path(directory) / f"flight-{stamp}.mcap"


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise NotImplementedError(f"cannot log {type(obj).__name__}")


class FlightLogWriter:
    """``with FlightLogWriter(path) as flog: flog.log("/state", t_s, {...})``."""

    def __init__(self, path: str | Path, *, queue_size: int = 4096, flush_interval_s: float = 0.5,
                 extra_channels: dict[str, dict[str, Any]] | None = None, max_file_s: float | None = 1800.0):
        """``max_file_s``: start a new file (``<name>-part2.mcap``, …) after this long. MCAP keeps
        its chunk index in memory until the file is finished (~20 MB an hour at our rates), so a
        long-running service rotates instead of growing."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.paths: list[Path] = [self.path]
        self.flush_interval_s = flush_interval_s
        self.max_file_s = max_file_s
        self.dropped = 0
        self.written = 0
        self._wall_minus_mono_ns = time.time_ns() - time.monotonic_ns()
        self._encoder = msgspec.json.Encoder(enc_hook=_enc_hook)
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._channel_props = {**CHANNELS, **(extra_channels or {})}
        self._channels: dict[str, int] = {}
        self._open_file(self.path)
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="flightlog", daemon=True)
        self._thread.start()

    def _open_file(self, path: Path) -> None:
        from mcap.writer import CompressionType, Writer

        self._file = open(path, "wb")
        self._writer = Writer(self._file, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="ringrotor")
        from onboard.interface.foxglove import schema_bytes

        schemas = {name: self._writer.register_schema(name, "jsonschema", schema_bytes(name))
                   for name in dict.fromkeys(FOXGLOVE_CHANNELS.values())}
        topics = [(t, self._writer.register_schema(t.strip("/"), "jsonschema", json_schema(t, props)))
                  for t, props in self._channel_props.items()]
        topics += [(t, schemas[name]) for t, name in FOXGLOVE_CHANNELS.items()]
        for topic, sid in topics:
            cid = self._writer.register_channel(topic, "json", sid)
            if self._channels.setdefault(topic, cid) != cid:   # ids are the same in every part
                raise RuntimeError("flight log: channel ids changed across parts")
        self._writer.flush()
        self._file_started = time.monotonic()

    def _rotate(self) -> None:
        self._writer.finish()
        self._file.close()
        part = len(self.paths) + 1
        self.path = self.paths[0].with_name(f"{self.paths[0].stem}-part{part}{self.paths[0].suffix}")
        self.paths.append(self.path)
        self._open_file(self.path)
        log.info("flight log continues in %s", self.path)

    def wall_ns(self, t_mono_s: float) -> int:
        """The log time (wall clock, ns) of the monotonic instant ``t_mono_s``: messages are queued
        by worker threads after their step and keep the step's instant. One offset per file (taken
        when it opened), so equal instants get equal log times. A stamp more than a minute from now
        (a test's injected clock) is logged at the present wall time."""
        if not -60.0 < time.monotonic() - t_mono_s < 60.0:
            return time.time_ns()
        return int(t_mono_s * 1e9) + self._wall_minus_mono_ns

    def log(self, topic: str, t_s: float, fields: dict[str, Any]) -> bool:
        """Queue one message (never blocks). False when dropped (queue full or closed). Its log
        time is the wall clock at ``t_s`` (service monotonic clock, s)."""
        channel = self._channels.get(topic)
        if channel is None:
            raise KeyError(f"unknown flight-log topic {topic!r}")
        if self._closed:
            return False
        data = self._encoder.encode({"t_s": t_s, **fields})
        try:
            self._queue.put_nowait((channel, self.wall_ns(t_s), data))
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def log_lazy(self, topic: str, build, log_time_ns: int | None = None) -> bool:
        """Queue a message that ``build()`` makes later, on the writer thread (never blocks; the
        caller's thread pays only the queueing). ``build`` returns the message's fields, or None
        to write nothing. False when dropped."""
        channel = self._channels.get(topic)
        if channel is None:
            raise KeyError(f"unknown flight-log topic {topic!r}")
        if self._closed:
            return False
        try:
            self._queue.put_nowait((channel, log_time_ns or time.time_ns(), build))
            return True
        except queue.Full:
            self.dropped += 1
            return False

    def _run(self) -> None:
        seq: dict[int, int] = {}
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=self.flush_interval_s / 2)
            except queue.Empty:
                item = ()
            if item is None:
                break
            if item:
                channel, log_time_ns, data = item
                if callable(data):
                    try:
                        fields = data()
                    except Exception:  # noqa: BLE001 - a bad scene message must not stop the log
                        log.exception("flight log: building a message failed")
                        fields = None
                    data = None if fields is None else self._encoder.encode(fields)
                if data is not None:
                    seq[channel] = seq.get(channel, 0) + 1
                    self._writer.add_message(channel, log_time_ns, data, log_time_ns, seq[channel])
                    self.written += 1
            now = time.monotonic()
            if now - last_flush >= self.flush_interval_s:
                self._writer.flush()  # closes the chunk: readable after a kill -9
                last_flush = now
                if self.max_file_s is not None and now - self._file_started >= self.max_file_s:
                    self._rotate()
                    seq.clear()

    def close(self, timeout_s: float = 5.0) -> None:
        """Write what is queued, the summary and the footer."""
        if self._closed:
            return
        self._closed = True
        try:
            self._queue.put(None, timeout=timeout_s)
        except queue.Full:
            log.error("flight log queue still full at close")
        self._thread.join(timeout_s)
        try:
            self._writer.finish()
        finally:
            self._file.close()
        if self.dropped:
            log.warning("flight log %s: %d messages dropped", self.path, self.dropped)

    def __enter__(self) -> "FlightLogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------- reader
@dataclass
class Topic:
    name: str
    messages: list[dict[str, Any]] = field(default_factory=list)
    log_time_ns: list[int] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.messages)

    @property
    def t_s(self) -> np.ndarray:
        return self.array("t_s")

    def array(self, name: str) -> np.ndarray:
        """A field as a float array, shape (N,) or (N, k); missing/None values are NaN."""
        rows = [m.get(name) for m in self.messages]
        width = next((len(r) for r in rows if isinstance(r, list)), None)
        if width is None:
            return np.array([np.nan if r is None else r for r in rows], dtype=float)
        nan_row = [np.nan] * width
        return np.array([[np.nan if v is None else v for v in r] if isinstance(r, list)
                         and len(r) == width else nan_row for r in rows], dtype=float)


@dataclass
class FlightLog:
    path: Path
    topics: dict[str, Topic]
    truncated: bool = False  # the file ended early (writer killed): read up to the last good chunk

    def __getitem__(self, topic: str) -> Topic:
        return self.topics.get(topic) or Topic(topic)


def read_flight_log(path: str | Path, topics: Iterable[str] | None = None) -> FlightLog:
    """Every message of a flight log, per topic, in file order. Tolerates a truncated tail.
    ``topics``: decode only these (a soak's log is big); the others stay empty."""
    from mcap.records import Channel, Footer, Message
    from mcap.stream_reader import StreamReader

    path = Path(path)
    wanted = None if topics is None else set(topics)
    channels: dict[int, str] = {}
    found: dict[str, Topic] = {} if wanted is None else {t: Topic(t) for t in wanted}
    complete = False
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, record_size_limit=256 * 2**20).records:
                if isinstance(record, Channel):
                    if wanted is None or record.topic in wanted:
                        channels[record.id] = record.topic
                        found.setdefault(record.topic, Topic(record.topic))
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic = found[channels[record.channel_id]]
                    topic.messages.append(json.loads(record.data))
                    topic.log_time_ns.append(record.log_time)
                elif isinstance(record, Footer):
                    complete = True
        except Exception as exc:  # a cut record or chunk: keep what was read before it
            log.info("flight log %s ends early: %s", path, exc or type(exc).__name__)
    return FlightLog(path, found, truncated=not complete)


def read_records(path: str | Path):
    """The raw records of an MCAP file: (schemas by id, channels by id, [(channel id,
    log_time_ns, data bytes)] in log-time order), up to a cut tail (replays and rewrites)."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas, channels, messages = {}, {}, []
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, record_size_limit=256 * 2**20).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    messages.append((rec.channel_id, rec.log_time, rec.data))
        except Exception as exc:  # noqa: BLE001 - a cut record or chunk: keep what was read before it
            log.info("%s ends early: %s", path, exc or type(exc).__name__)
    messages.sort(key=lambda m: m[1])
    return schemas, channels, messages
