"""One MCAP file per site and run: what the site saw, step by step, in a form Foxglove opens.

Format: zstd-compressed chunks; every channel carries JSON messages (message encoding "json")
described by a JSON Schema (schema encoding "jsonschema"), which is what Foxglove expects for
JSON data. Log times are nanoseconds on whatever time base the caller chooses (wall clock
``time.time_ns()`` in real time, so Foxglove shows absolute time and sites line up; ``k * dt``
in lockstep); messages also carry the step index ``k`` because records align by step, not by
arrival time.

Conventions every channel keeps (and tests/runtime/records/test_mcap.py checks):

- Units: the description of every numeric field ends with its unit in brackets, ``[W]``,
  ``[ms]``, ``[steps]``, ``[-]`` for a dimensionless one (an index, a count, a fraction). SI,
  except the fields whose name says otherwise (``delay_ms``, ``lateness_us``, ``age`` in
  steps); the unit of a site signal comes from records.units.
- Non-finite numbers are left out: JSON has no NaN or infinity, so a field whose value is not
  finite is omitted from that message (inside a list, where nothing can be omitted, it is
  ``null``), and the schemas require every field but the numbers. Not ``null`` in a field:
  Foxglove's JSON Schema reader takes one type per field and refuses ``["number", "null"]``.
- Schemas stay within what that reader takes: each field one of boolean, string, number,
  integer, object, an array of one of these, or an enumeration (``oneOf`` numeric constants).
- Events are Foxglove's well-known ``foxglove.Log`` (timestamp, level, message, name, file,
  line), so its Log panel lists them; idhil's ``kind``, ``cause``, ``k`` and figures ride along.

Live view: a recorder given a ``live`` sink (records.live_view) hands every message it writes,
already encoded, to it as well, on channels registered from the same ``Channel`` and the same
schema bytes: the live stream and the file cannot disagree on a topic or a schema.

Surviving a kill: the mcap ``Writer`` keeps the open chunk in memory and only writes it when
the chunk is closed. The recorder closes it itself -- ``Writer.flush()`` finishes the chunk in
progress and flushes the stream -- whenever ``flush_interval_s`` of wall time has passed or the
chunk holds ``max_chunk_bytes``, then flushes the file object, so each closed chunk has gone
through ``write(2)`` into the kernel's page cache. A SIGKILL ends the process, not the kernel:
those bytes reach the file. What is lost is the open chunk (at most one flush interval) and
the summary/footer, which ``read_messages`` does not need: it reads records front to back and
stops at the last whole one. Power loss is another matter: pass ``fsync=True`` to also push
every chunk to the disk, at the price of a blocking ``fsync`` (milliseconds on a real disk) in
the step loop every flush interval.

Coupling instances are recorded as two messages, because in real time the two instances live
in two processes: the sender records what it computed and sent (``coupling_sent_channel``:
``sender``), the receiver what it held, the correction it added and what it applied
(``coupling_received_channel``: ``held``, ``correction``, ``receiver``, ``age``, ``stale``).
``e(k) = c_sender(k) - c_receiver(k)`` is formed offline by joining the two sites' files on
``k``. The field names are coupling.npz's and the exports' (records.units.COUPLING_FIELDS);
files written before they were (``value``, ``u``) are read back under the new names
(``read_messages``).

Not thread-safe: one recorder belongs to one step loop.
"""

from __future__ import annotations

import io
import json
import math
import os
import struct
import time
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Protocol

from mcap.data_stream import RecordBuilder
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import (
    Attachment,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.records import Channel as McapChannel
from mcap.stream_reader import StreamReader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from idhil.runtime.records.units import DIMENSIONLESS, lookup

_MAGIC_LEN = 8
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length: the framing of every MCAP record
# A message record is its 8+8+2+4+8 byte header plus the JSON; the framing adds 9 more.
_MESSAGE_OVERHEAD = 39
# Chunks are closed by the recorder (time or size), never by the Writer's own size rule, so
# that every chunk close is followed by a file flush.
_NEVER = 1 << 62


@dataclass(frozen=True)
class Channel:
    """What a recorder channel carries: its topic and the JSON Schema of its messages."""

    topic: str  # e.g. "/vehicle/coupling/P_batt_des/sent"
    schema_name: str  # e.g. "idhil.CouplingSent"
    schema: dict[str, Any]  # JSON Schema of the message; "type" must be "object"


class LiveSink(Protocol):
    """Where a recorder also sends its messages as they are written (records.live_view)."""

    def add_channel(self, topic: str, schema_name: str, schema: bytes) -> Any: ...

    def log(self, channel: Any, data: bytes, log_time_ns: int) -> None: ...

    def close_channel(self, channel: Any) -> None: ...


class McapRecorder:
    """Writes one MCAP file; use as a context manager so the file is finished even on errors.

    ``flush_interval_s`` [s] bounds what a killed process loses: the chunk in progress is
    closed and written once this much wall time has passed since the last flush (checked on
    every ``write``). ``max_chunk_bytes`` [B] closes it earlier when messages are large or
    many. ``fsync`` additionally forces every closed chunk to the disk (see the module
    docstring). ``events`` is the channel ``event()`` writes to (default topic "/events"),
    ``source`` the name its foxglove.Log messages carry (the site). ``live``, if given, gets
    every message too (see the module docstring). ``attachments`` ({name: (media type,
    data)}) are written at the start, beside the metadata (e.g. the config the run used).
    """

    def __init__(
        self,
        path: Path,
        profile: str = "idhil",
        flush_interval_s: float = 0.5,
        metadata: dict[str, str] | None = None,
        *,
        max_chunk_bytes: int = 1 << 20,
        fsync: bool = False,
        events: Channel | None = None,
        source: str = "idhil",
        live: LiveSink | None = None,
        attachments: dict[str, tuple[str, bytes]] | None = None,
    ) -> None:
        if flush_interval_s <= 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        self.path = Path(path)
        self._file: BinaryIO = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(
            self._file,
            chunk_size=_NEVER,
            compression=CompressionType.ZSTD,
            enable_crcs=True,
        )
        self._flush_interval_ns = round(flush_interval_s * 1e9)
        self._max_chunk_bytes = max_chunk_bytes
        self._fsync = fsync
        # One JSON encoder for the life of the recorder: json.dumps with non-default options
        # builds a new encoder on every call, which is most of its cost for small messages.
        self._encoder = json.JSONEncoder(
            separators=(",", ":"), check_circular=False, default=_jsonable
        )
        self._schema_ids: dict[tuple[str, bytes], int] = {}
        self._topics: dict[str, tuple[int, tuple[str, bytes]]] = {}
        self._sequence: dict[int, int] = {}
        self._pending_bytes = 0
        self._last_log_time_ns = 0
        self._closed = False
        self._source = source
        self._live = live
        self._live_channels: dict[int, Any] = {}
        self._writer.start(profile=profile)
        if metadata:
            self._writer.add_metadata("idhil", dict(metadata))
        now = time.time_ns()
        for name, (media_type, data) in (attachments or {}).items():
            self._writer.add_attachment(now, now, name, media_type, data)
        # Header and metadata on disk at once: a run killed before its first chunk still
        # leaves a file that says what it was.
        self._file.flush()
        self._next_flush_ns = time.monotonic_ns() + self._flush_interval_ns
        self._events_id = self.add_channel(events or events_channel(""))

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        try:
            if exc_type is not None and not self._closed:
                # The file then says why it ends where it ends.
                self.event(self._last_log_time_ns, "abort", f"{exc_type.__name__}: {exc}")
        finally:
            self.close()

    def add_channel(self, ch: Channel) -> int:
        """Register a channel (its schema once per distinct schema); return its id for
        ``write``. Adding the same topic again with the same schema returns the same id."""
        self._check_open()
        schema_bytes = _schema_bytes(ch)
        key = (ch.schema_name, schema_bytes)
        known = self._topics.get(ch.topic)
        if known is not None:
            if known[1] != key:
                raise ValueError(f"topic {ch.topic!r} already has a different schema")
            return known[0]
        schema_id = self._schema_ids.get(key)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                ch.schema_name, SchemaEncoding.JSONSchema, schema_bytes
            )
            self._schema_ids[key] = schema_id
        channel_id = self._writer.register_channel(ch.topic, MessageEncoding.JSON, schema_id)
        self._topics[ch.topic] = (channel_id, key)
        self._sequence[channel_id] = 0
        if self._live is not None:
            self._live_channels[channel_id] = self._live.add_channel(
                ch.topic, ch.schema_name, schema_bytes)
        return channel_id

    def write(
        self,
        channel_id: int,
        log_time_ns: int,
        message: dict[str, Any],
        publish_time_ns: int | None = None,
        live: bool = True,
    ) -> None:
        """Append one message; ``log_time_ns`` [ns] on the caller's time base,
        ``publish_time_ns`` [ns] defaults to it; ``live=False`` keeps it out of the live view
        (a decimated step). Runs in the step loop: most of its cost is JSON encoding and the
        mcap Writer's own per-message bookkeeping (bench/live.py times it)."""
        if self._closed:
            raise ValueError(f"recorder for {self.path} is closed")
        text = self._encoder.encode(message)
        if "NaN" in text or "Infinity" in text:
            # Rare (a string may contain the word too): re-encode without the non-finite.
            text = self._encoder.encode(_finite(message))
        data = text.encode()
        seq = self._sequence[channel_id] + 1
        self._sequence[channel_id] = seq
        self._writer.add_message(
            channel_id,
            log_time_ns,
            data,
            log_time_ns if publish_time_ns is None else publish_time_ns,
            seq,
        )
        if live and self._live is not None:
            self._live.log(self._live_channels[channel_id], data, log_time_ns)
        self._last_log_time_ns = log_time_ns
        self._pending_bytes += len(data) + _MESSAGE_OVERHEAD
        if (
            self._pending_bytes >= self._max_chunk_bytes
            or time.monotonic_ns() >= self._next_flush_ns
        ):
            self.flush()

    def event(self, log_time_ns: int, kind: str, cause: str, **fields: Any) -> None:
        """Record something that happened, as a foxglove.Log: ``kind`` is what ("clamp",
        "trip", "abort", "stale", "overrun", ...; it sets the level), ``cause`` why, in words;
        ``fields`` add figures (SI units, unit in the name, e.g. ``P_W=...``)."""
        sec, nsec = divmod(max(0, log_time_ns), 1_000_000_000)
        self.write(self._events_id, log_time_ns, {
            "timestamp": {"sec": sec, "nsec": nsec}, "level": event_level(kind),
            "message": f"{kind}: {cause}", "name": self._source, "file": "", "line": 0,
            "kind": kind, "cause": cause, **fields,
        })

    def flush(self) -> None:
        """Close the chunk in progress and push it to the file (and the disk with ``fsync``).
        Called by ``write`` on its own; call it at the end of a phase to be sure."""
        self._check_open()
        self._writer.flush()  # finishes the open chunk, writes it and flushes the stream
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._pending_bytes = 0
        self._next_flush_ns = time.monotonic_ns() + self._flush_interval_ns

    def close(self) -> None:
        """Write the last chunk, the summary (indexes, statistics) and the footer. Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._live is not None:
            for handle in self._live_channels.values():
                self._live.close_channel(handle)
        try:
            self._writer.finish()
            self._file.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"recorder for {self.path} is closed")


def _jsonable(obj: Any) -> Any:
    """numpy scalars and arrays (duck-typed: no numpy import here) as plain JSON values."""
    if hasattr(obj, "item") and getattr(obj, "ndim", 0) == 0:
        return obj.item()
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


_LEFT_OUT = object()  # a non-finite number: dropped from a mapping, null inside a list


def _finite(obj: Any) -> Any:
    """`obj` with every non-finite number left out of its mapping (null in a list)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else _LEFT_OUT
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            v = _finite(v)
            if v is not _LEFT_OUT:
                out[k] = v
        return out
    if isinstance(obj, list | tuple):
        return [None if v is _LEFT_OUT else v for v in map(_finite, obj)]
    if hasattr(obj, "tolist"):
        return _finite(_jsonable(obj))
    return obj


# --- reading -------------------------------------------------------------------------------


class _Prefix(io.RawIOBase):
    """The first ``limit`` bytes of a file, as a stream that ends there."""

    def __init__(self, f: BinaryIO, limit: int) -> None:
        self._f = f
        self._left = limit

    def readable(self) -> bool:
        return True

    def readinto(self, buffer: Any) -> int:
        view = memoryview(buffer)[: self._left]
        n = self._f.readinto(view) or 0
        self._left -= n
        return n


def _whole_records_end(f: BinaryIO) -> int:
    """Offset just past the last whole record (just past the closing magic if the file was
    finished). A killed writer may leave a record cut anywhere; only the 9-byte framing of
    each record is read here, contents are skipped."""
    size = f.seek(0, io.SEEK_END)
    if size < _MAGIC_LEN:
        return 0
    pos = _MAGIC_LEN
    while pos + _RECORD_HEAD.size <= size:
        f.seek(pos)
        opcode, length = _RECORD_HEAD.unpack(f.read(_RECORD_HEAD.size))
        end = pos + _RECORD_HEAD.size + length
        if end > size:
            break
        pos = end
        if opcode == Opcode.FOOTER:
            # The closing magic only if all of it is there: the footer is the last record.
            return pos + _MAGIC_LEN if pos + _MAGIC_LEN <= size else pos
    return pos


def _records(path: Path) -> Iterator[McapRecord]:
    """Every record of the file in file order, chunks opened; stops cleanly at the end of
    the last whole record of a file that was never finished."""
    with open(path, "rb") as f:
        end = _whole_records_end(f)
        f.seek(0)
        reader = StreamReader(_Prefix(f, end), validate_crcs=True)
        try:
            yield from reader.records
        except EndOfFile:
            # An unfinished file ends after a whole record, where a footer would follow.
            return


# Field names of the coupling channels before they took coupling.npz's (idhil <= 0.x files):
# schema name -> {old name: new name}.
_RENAMED = {
    "idhil.CouplingSent": {"value": "sender"},
    "idhil.CouplingReceived": {"u": "correction", "value": "receiver"},
}


def _renamed(message: dict[str, Any], names: dict[str, str]) -> dict[str, Any]:
    return {names.get(k, k): v for k, v in message.items()}


def read_messages(
    path: Path, topics: set[str] | None = None
) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """Yield ``(topic, log_time_ns, message)`` in the order written. Works on a file whose
    writer was killed: it reads front to back (no summary needed) and returns what the last
    whole chunk holds. Coupling messages of files written before the fields took their
    present names come back under those names."""
    channels: dict[int, tuple[str, dict[str, str]]] = {}
    renames: dict[int, dict[str, str]] = {}
    for record in _records(Path(path)):
        if isinstance(record, Message):
            topic, names = channels[record.channel_id]
            if topics is None or topic in topics:
                msg = json.loads(record.data)
                yield topic, record.log_time, _renamed(msg, names) if names else msg
        elif isinstance(record, McapChannel):
            channels[record.id] = (record.topic, renames.get(record.schema_id, {}))
        elif isinstance(record, Schema):
            props = json.loads(record.data or b"{}").get("properties", {})
            old = _RENAMED.get(record.name, {})
            renames[record.id] = {a: b for a, b in old.items() if a in props}


def summarize(path: Path) -> dict[str, Any]:
    """What a file holds, for reports and tests: ``complete`` (finished with a footer, i.e.
    not killed), ``profile``, ``metadata`` ({name: {key: value}}), ``messages`` (total) and
    ``topics``: {topic: {"schema", "count", "first_log_time_ns", "last_log_time_ns"}}.
    A channel shows up only if a written chunk declared it."""
    channels: dict[int, str] = {}
    schemas: dict[int, str] = {}
    topics: dict[str, dict[str, Any]] = {}
    metadata: dict[str, dict[str, str]] = {}
    profile = ""
    complete = False
    total = 0
    for record in _records(Path(path)):
        if isinstance(record, Message):
            entry = topics[channels[record.channel_id]]
            if entry["count"] == 0:
                entry["first_log_time_ns"] = record.log_time
            entry["count"] += 1
            entry["last_log_time_ns"] = record.log_time
            total += 1
        elif isinstance(record, McapChannel):
            channels[record.id] = record.topic
            topics.setdefault(
                record.topic,
                {
                    "schema": schemas.get(record.schema_id, ""),
                    "count": 0,
                    "first_log_time_ns": None,
                    "last_log_time_ns": None,
                },
            )
        elif isinstance(record, Schema):
            schemas[record.id] = record.name
        elif isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
        elif isinstance(record, Header):
            profile = record.profile
        elif isinstance(record, Footer):
            complete = True
    return {
        "complete": complete,
        "profile": profile,
        "metadata": metadata,
        "messages": total,
        "topics": topics,
    }


def append_event(path: Path, log_time_ns: int, kind: str, cause: str, source: str,
                 metadata: tuple[str, dict[str, str]] | None = None, **fields: Any) -> None:
    """Append a foxglove.Log event (and a metadata record) to a file another process wrote
    and closed, e.g. the run's verdict once the coordinator has decided it. MCAP has no
    append. A finished file keeps its data section byte for byte: the new records follow it
    in a chunk of their own, and the summary is the old one with them added (`_append_tail`,
    milliseconds). A file without a summary (its writer was killed) or without a foxglove.Log
    channel is copied record by record, up to its last whole record, into a new one that ends
    with the event (`_copy`, seconds for a long run). Either is written beside the file and
    renamed over it, so a reader never sees half of it."""
    path = Path(path)
    sec, nsec = divmod(max(0, log_time_ns), 1_000_000_000)
    message = {"timestamp": {"sec": sec, "nsec": nsec}, "level": event_level(kind),
               "message": f"{kind}: {cause}", "name": source, "file": "", "line": 0,
               "kind": kind, "cause": cause, **fields}
    data = json.dumps(_finite(message), separators=(",", ":"), default=_jsonable).encode()
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(path, "rb") as src, open(tmp, "wb") as f:
            if not _append_tail(src, f, log_time_ns, data, metadata):
                f.seek(0)
                f.truncate()
                _append_copy(path, f, log_time_ns, data, metadata)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _append_copy(path: Path, f: BinaryIO, log_time_ns: int, data: bytes,
                 metadata: tuple[str, dict[str, str]] | None) -> None:
    w = Writer(f, compression=CompressionType.ZSTD, enable_crcs=True)
    events = _copy(path, w)
    if events is None:
        events = w.register_channel(
            "/events", MessageEncoding.JSON,
            w.register_schema("foxglove.Log", SchemaEncoding.JSONSchema,
                              _schema_bytes(events_channel(""))))
    w.add_message(events, log_time_ns, data, log_time_ns)
    if metadata is not None:
        w.add_metadata(metadata[0], metadata[1])
    w.finish()


_FOOTER_LEN = 9 + 8 + 8 + 4  # opcode, length, summary start, summary offset start, crc
_DATA_END_LEN = 9 + 4


def _append_tail(src: BinaryIO, f: BinaryIO, log_time_ns: int, data: bytes,
                 metadata: tuple[str, dict[str, str]] | None) -> bool:
    """Write into `f` the finished MCAP `src` with a chunk holding one message (`data`, on
    its foxglove.Log channel) and a metadata record added after its data section, and its
    summary rebuilt with them; False (nothing usable written) for a file without a footer,
    a summary, statistics or a foxglove.Log channel."""
    size = src.seek(0, io.SEEK_END)
    if size < _MAGIC_LEN * 2 + _FOOTER_LEN + _DATA_END_LEN:
        return False
    src.seek(size - _MAGIC_LEN - _FOOTER_LEN)
    tail = src.read(_FOOTER_LEN)
    if tail[0] != Opcode.FOOTER:
        return False
    summary_start = struct.unpack_from("<Q", tail, 9)[0]
    data_end = summary_start - _DATA_END_LEN
    if summary_start == 0 or data_end < _MAGIC_LEN:
        return False
    src.seek(data_end)
    if src.read(1)[0] != Opcode.DATA_END:
        return False
    src.seek(0)
    try:
        summary = make_reader(src).get_summary()
    except (McapError, ValueError, struct.error):
        return False
    logs = [c.id for c in (summary.channels.values() if summary else ())
            if summary.schemas.get(c.schema_id) is not None
            and summary.schemas[c.schema_id].name == "foxglove.Log"]
    if summary is None or summary.statistics is None or not logs:
        return False
    channel = logs[0]
    src.seek(0)
    _copy_bytes(src, f, data_end)

    st = summary.statistics
    body = RecordBuilder()
    Message(channel, log_time_ns, data, log_time_ns,
            st.channel_message_counts.get(channel, 0) + 1).write(body)
    chunk_data = body.end()
    tail_records = RecordBuilder()
    Chunk("", chunk_data, log_time_ns, log_time_ns, zlib.crc32(chunk_data),
          len(chunk_data)).write(tail_records)
    chunk_length = tail_records.count
    MessageIndex(channel, [(log_time_ns, 0)]).write(tail_records)
    index_length = tail_records.count - chunk_length
    chunk_index = ChunkIndex(chunk_length, data_end, "", len(chunk_data), log_time_ns,
                             index_length, {channel: data_end + chunk_length}, log_time_ns,
                             len(chunk_data))
    metadata_indexes = list(summary.metadata_indexes)
    if metadata is not None:
        start = tail_records.count
        Metadata(metadata[0], metadata[1]).write(tail_records)
        metadata_indexes.append(MetadataIndex(data_end + start, tail_records.count - start,
                                              metadata[0]))
    DataEnd(0).write(tail_records)  # 0: the data section's CRC is not given
    f.write(tail_records.end())

    counts = dict(st.channel_message_counts)
    counts[channel] = counts.get(channel, 0) + 1
    stats = Statistics(
        attachment_count=st.attachment_count, channel_count=st.channel_count,
        channel_message_counts=counts, chunk_count=st.chunk_count + 1,
        message_count=st.message_count + 1,
        message_end_time=max(st.message_end_time, log_time_ns),
        message_start_time=(min(st.message_start_time, log_time_ns) if st.message_count
                            else log_time_ns),
        metadata_count=st.metadata_count + (metadata is not None),
        schema_count=st.schema_count)
    groups = [(Opcode.SCHEMA, list(summary.schemas.values())),
              (Opcode.CHANNEL, list(summary.channels.values())),
              (Opcode.STATISTICS, [stats]),
              (Opcode.CHUNK_INDEX, [*summary.chunk_indexes, chunk_index]),
              (Opcode.ATTACHMENT_INDEX, list(summary.attachment_indexes)),
              (Opcode.METADATA_INDEX, metadata_indexes)]
    new_start = f.tell()
    out = RecordBuilder()
    offsets = []
    for opcode, records in groups:
        begin = out.count
        for r in records:
            r.write(out)
        if records:
            offsets.append(SummaryOffset(opcode, new_start + begin, out.count - begin))
    offset_start = new_start + out.count
    for o in offsets:
        o.write(out)
    Footer(new_start, offset_start, 0).write(out)  # 0: the summary's CRC is not given
    f.write(out.end())
    f.write(MCAP0_MAGIC)
    return True


def _copy_bytes(src: BinaryIO, f: BinaryIO, n: int) -> None:
    while n > 0:
        block = src.read(min(n, 1 << 20))
        if not block:
            raise ValueError("file ended early")
        f.write(block)
        n -= len(block)


def _copy(path: Path, w: Writer) -> int | None:
    """Every record of `path` into writer `w` (started with the file's profile); returns
    the new id of its foxglove.Log channel, if it has one."""
    schemas: dict[int, int] = {}
    schema_names: dict[int, str] = {}
    channels: dict[int, int] = {}
    events = None
    started = False
    for record in _records(path):
        if isinstance(record, Header):
            w.start(profile=record.profile, library=record.library)
            started = True
        elif isinstance(record, Schema) and record.id not in schemas:
            schemas[record.id] = w.register_schema(record.name, record.encoding, record.data)
            schema_names[record.id] = record.name
        elif isinstance(record, McapChannel) and record.id not in channels:
            channels[record.id] = w.register_channel(
                record.topic, record.message_encoding, schemas.get(record.schema_id, 0),
                dict(record.metadata))
            if schema_names.get(record.schema_id) == "foxglove.Log":
                events = channels[record.id]
        elif isinstance(record, Message):
            w.add_message(channels[record.channel_id], record.log_time, record.data,
                          record.publish_time, record.sequence)
        elif isinstance(record, Metadata):
            w.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            w.add_attachment(record.create_time, record.log_time, record.name,
                             record.media_type, record.data)
    if not started:
        w.start(profile="idhil")
    return events


def _schema_bytes(ch: Channel) -> bytes:
    return json.dumps(ch.schema, separators=(",", ":"), sort_keys=True).encode()


# --- the channels the sites record ---------------------------------------------------------

# foxglove.Log levels (Foxglove's well-known schema), and the level each event kind is shown at.
LOG_LEVELS = {"UNKNOWN": 0, "DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}
_EVENT_LEVELS = {
    **dict.fromkeys(("trip", "estop", "abort", "aborted", "error"), LOG_LEVELS["ERROR"]),
    **dict.fromkeys(("hold", "ramp", "clamp", "stale", "overrun", "warning", "announced",
                     "degraded"), LOG_LEVELS["WARNING"]),
}


def event_level(kind: str) -> int:
    """The foxglove.Log level an event of `kind` is shown at (INFO unless it is a fault)."""
    return _EVENT_LEVELS.get(kind, LOG_LEVELS["INFO"])


def _number(description: str, unit: str) -> dict[str, Any]:
    return {"type": "number", "description": f"{description} [{unit}]"}


def _integer(description: str, unit: str = DIMENSIONLESS) -> dict[str, Any]:
    return {"type": "integer", "description": f"{description} [{unit}]"}


def _flag(description: str) -> dict[str, Any]:
    return {"type": "boolean", "description": description}


def _text(description: str) -> dict[str, Any]:
    return {"type": "string", "description": description}


def _step_fields() -> dict[str, Any]:
    return {
        "k": _integer("step index, common to all sites"),
        "t": _number("simulated time k dt", "s"),
    }


def _channel(
    topic: str,
    name: str,
    description: str,
    properties: dict[str, Any],
    *,
    extra: Any = False,
    optional: tuple[str, ...] = (),
) -> Channel:
    """A channel whose schema is titled by its name. Required: every field but the numbers
    (a non-finite number is left out of its message; ``t`` is always finite) and `optional`."""
    required = [
        n for n, p in properties.items()
        if (p.get("type") != "number" or n == "t") and n not in optional
    ]
    schema = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": name,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": required,
        "additionalProperties": extra,
    }
    return Channel(topic, name, schema)


def _unit(signal: str) -> str:
    info = lookup(signal)
    return info.unit if info is not None else "SI unit of the signal"


def coupling_sent_channel(site: str, signal: str) -> Channel:
    """At the sender, every step: the sender instance c_sender(k) as computed and sent."""
    return _channel(
        f"/{site}/coupling/{signal}/sent", "idhil.CouplingSent",
        "Sender instance of a coupling variable at step k.",
        {
            **_step_fields(),
            "sender": _number("c_sender(k), as computed and sent", _unit(signal)),
            "seq": _integer("sequence number of the sample sent"),
        },
    )


def coupling_received_channel(site: str, signal: str) -> Channel:
    """At the receiver, every step: the sample held, the correction added, what was applied."""
    unit = _unit(signal)
    return _channel(
        f"/{site}/coupling/{signal}/received", "idhil.CouplingReceived",
        "Receiver instance of a coupling variable at step k; held and receiver are left out "
        "until a first sample has arrived.",
        {
            **_step_fields(),
            "held": _number("newest sample held (zero-order hold)", unit),
            "correction": _number("feedforward correction u(k) added", unit),
            "receiver": _number("c_receiver(k) = held + correction, applied", unit),
            "age": _integer("k minus the held sample's step tag", "steps"),
            "stale": _flag("held sample older than the staleness limit"),
        },
    )


def signals_channel(site: str, names: Sequence[str] = ()) -> Channel:
    """Every step: the site's own signals by name, in SI units; each of `names` is described
    with its unit and meaning (records.units)."""
    described = {}
    for n in names:
        info = lookup(n)
        if info is not None:
            described[n] = _number(info.description, info.unit)
    return _channel(
        f"/{site}/signals", "idhil.SiteSignals", "A site's signals at step k.",
        {
            **_step_fields(),
            "values": {
                "type": "object",
                "description": "signal name -> value, SI; each signal's unit in its description",
                "properties": described,
                "additionalProperties": {"type": "number"},
            },
        },
    )


def link_sample_channel(site: str, link: str) -> Channel:
    """At the receiver, per arriving sample: its one-way delay and whether it was used."""
    return _channel(
        f"/{site}/link/{link}/samples", "idhil.LinkSample",
        "One sample arriving on a coupling link.",
        {
            "k": _integer("receiver's step at arrival"),
            "seq": _integer("sample sequence number"),
            "k_sent": _integer("step tag of the sample"),
            "delay_ms": _number("one-way delay, corrected by the clock-offset estimate", "ms"),
            "accepted": _flag("false: not taken (older than the sample held, or refused)"),
            "refused": _text("why the receiver refused it (only for a refused sample)"),
        },
        optional=("refused",),
    )


def link_stats_channel(site: str, link: str) -> Channel:
    """At the receiver, at the end of a run: the link's counts and delay figures."""
    return _channel(
        f"/{site}/link/{link}/stats", "idhil.LinkStats",
        "Statistics of a coupling link over a run; more numeric figures may be added.",
        {
            **_step_fields(),
            "received": _integer("samples that arrived, taken or discarded as reordered"),
            "lost": _integer("samples sent that never arrived during the run"),
            "reordered": _integer("samples discarded as older than the held one"),
            "malformed": _integer("samples refused by the receiver's checks"),
            "stale": _flag("held sample past the staleness limit at the end"),
            "stale_steps": _integer("steps whose held sample was older than the limit", "steps"),
            "delay_ms_p50": _number("median one-way delay", "ms"),
            "delay_ms_p99": _number("99th percentile one-way delay", "ms"),
            "delay_ms_max": _number("largest one-way delay", "ms"),
            "gap_ms_max": _number("longest time without a fresh sample", "ms"),
            "offset_ms": _number("clock offset estimate, sender minus receiver", "ms"),
        },
        extra={"type": "number"},
    )


def clock_channel(site: str) -> Channel:
    """Every step of the wall clock: how late the step began, the late and missed steps so
    far, and how long the step took until it was recorded."""
    return _channel(
        f"/{site}/clock", "idhil.ClockLateness", "The fixed-step clock at step k.",
        {
            **_step_fields(),
            "lateness_us": _number("time past the step's deadline when it began", "us"),
            "late_steps": _integer("steps begun a whole step or more late so far (caught up)"),
            "missed": _integer("steps skipped so far"),
            "step_us": _number("time from the step's start to its record: step, device "
                               "and sends", "us"),
        },
    )


def clock_stats_channel(site: str) -> Channel:
    """At the end of a run: the wall clock's lateness statistics over the run."""
    return _channel(
        f"/{site}/clock/stats", "idhil.ClockStats", "The fixed-step clock over a run.",
        {
            **_step_fields(),
            "steps": _integer("steps that ran"),
            "missed": _integer("steps skipped"),
            "late_steps": _integer("steps begun a whole step or more late (caught up)"),
            "p50_us": _number("median lateness", "us"),
            "p99_us": _number("99th percentile lateness", "us"),
            "max_us": _number("largest lateness", "us"),
            "mean_us": _number("mean lateness", "us"),
            "cpu_fraction": _number("CPU the clock itself used, over the run's wall time",
                                    DIMENSIONLESS),
            "spin_us": _number("spin stretch before each deadline at the end", "us"),
            "timer": _text("the timer the clock slept on: timerfd or call_at"),
            "bin_edges_us": {"type": "array", "items": {"type": "integer"},
                             "description": "upper edges of the lateness histogram's bins [us]"},
            "histogram": {"type": "array", "items": {"type": "integer"},
                          "description": "steps per lateness bin, the last one open-ended [-]"},
        },
    )


def events_channel(site: str) -> Channel:
    """Things that happened (clamps, trips, aborts, stale links, e-stops, safe states) as
    Foxglove's well-known foxglove.Log, so its Log panel lists them; idhil's own fields ride
    along. ``site=""`` gives the topic "/events"."""
    level = {
        "title": "foxglove.LogLevel",
        "description": "log level",
        "oneOf": [{"title": name, "const": value} for name, value in LOG_LEVELS.items()],
    }
    return _channel(
        f"/{site}/events" if site else "/events", "foxglove.Log",
        "An event, as a foxglove.Log; further fields carry figures, unit in the name (P_W).",
        {
            "timestamp": {
                "type": "object",
                "title": "time",
                "description": "when it happened (wall clock)",
                "properties": {
                    "sec": {"type": "integer", "minimum": 0,
                            "description": "seconds since the Unix epoch [s]"},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999,
                             "description": "nanoseconds past sec [ns]"},
                },
                "required": ["sec", "nsec"],
            },
            "level": level,
            "message": _text("kind: cause"),
            "name": _text("the site it happened at"),
            "file": _text("source file (empty: an event of the run, not of the code)"),
            "line": {"type": "integer", "minimum": 0, "description": "line in the file [-]"},
            "kind": _text("what: clamp, hold, ramp, trip, estop, abort, announced, "
                          "safe_state, warning, ..."),
            "cause": _text("why, in words"),
            "k": _integer("step at which it happened"),
        },
        extra=True,
        optional=("k",),
    )
