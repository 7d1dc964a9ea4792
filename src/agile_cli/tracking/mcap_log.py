"""The rollout log of a training run: JSON messages in MCAP files.

What: the training loop records one ``/episode`` message per finished episode, one
``/epoch`` summary per epoch, and the occasional ``/curriculum``, ``/impact_test`` and
``/event`` message (schemas in ``agile_cli.tracking.schemas``). They go to
``<run_dir>/rollouts.mcap``, an MCAP file (https://mcap.dev) with JSON-encoded messages
and the JSON Schema of every topic embedded, so any MCAP tool can open it.

Why it must survive a kill: training runs for hours and is often stopped with SIGKILL
(out of memory, a scheduler, Ctrl-C twice). MCAP groups messages into compressed chunks
and writes its index at the end, so a killed writer leaves a file without an index and
possibly with a half-written chunk. Therefore:

* ``McapLogWriter.flush()`` (called once per epoch) ends the open chunk and fsyncs, so
  everything written before it is on disk as complete chunks;
* ``read_messages`` reads intact files through the index and falls back to a
  sequential scan for damaged ones, yielding every message of every complete chunk and
  stopping quietly at the damage;
* ``recover`` rewrites a damaged file as a complete, indexed one.

Segments: MCAP files cannot be appended to, so a resumed run writes a new segment next
to the old ones: ``rollouts.mcap``, ``rollouts.001.mcap``, ``rollouts.002.mcap``, ...
``next_segment_path`` names the next one, ``segment_paths`` lists them in order and
``read_run_log`` reads them all as one stream.
"""

from __future__ import annotations

import io
import json
import os
import re
import struct
import time
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Literal

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import McapReader, make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from agile_cli.errors import AgileError
from agile_cli.jsonable import plain_json
from agile_cli.tracking.manifest import atomic_output
from agile_cli.tracking.schemas import TOPICS, check_message

ROLLOUT_LOG_NAME = "rollouts.mcap"

# Every MCAP file starts and ends with these 8 bytes.
MCAP_MAGIC = b"\x89MCAP0\r\n"

# Each MCAP record starts with a 1-byte opcode and an 8-byte little-endian body length.
_RECORD_HEADER = struct.Struct("<BQ")

_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}

# What decoding a complete but corrupt chunk can raise: a bad CRC (ValueError), a bad
# zstd or lz4 stream (ZstdError, RuntimeError), or a malformed record inside it.
_CHUNK_DAMAGE = (McapError, ValueError, RuntimeError, struct.error, zstandard.ZstdError)


class McapLogError(AgileError):
    """A rollout log cannot be read at all: missing, unreadable, or not MCAP."""


@dataclass(frozen=True, slots=True)
class LogMessage:
    """One decoded message of the rollout log."""

    topic: str
    log_time_ns: int
    data: dict[str, Any]


# --------------------------------------------------------------------------- writing


class McapLogWriter:
    """Writes rollout-log messages to a new MCAP file.

    Use as a context manager, or call ``close()``: closing writes the index (summary
    and footer) that makes the file complete. Call ``flush()`` at points where losing
    the messages written so far would hurt; after it they survive a kill of the process.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = 256 * 1024,
        compression: Literal["zstd", "lz4", "none"] = "zstd",
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(
                f"compression must be one of {list(_COMPRESSION)}, got {compression!r}"
            )
        self.path = Path(path)
        # "x": never overwrite an earlier log; a resumed run uses next_segment_path().
        self._file = open(self.path, "xb")
        self._writer = Writer(
            self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression]
        )
        self._writer.start()
        self._channel_ids: dict[str, int] = {}
        self._sequences: dict[str, int] = {}
        self._closed = False

    def __enter__(self) -> McapLogWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        # Close even on an exception: a complete file is better than a truncated one.
        self.close()

    def write(
        self, topic: str, message: Mapping[str, Any], *, log_time_ns: int | None = None
    ) -> None:
        """Append ``message`` to ``topic``, stamped ``log_time_ns`` (default: now).

        Raises ValueError for an unknown topic, a missing required field or a wrongly
        typed one, and TypeError for a value that has no JSON form.
        """
        self._check_open()
        data = plain_json(message, "message", strict=True)
        check_message(topic, data)
        log_time = time.time_ns() if log_time_ns is None else int(log_time_ns)
        if not 0 <= log_time < 2**64:
            raise ValueError(f"log_time_ns must fit in an unsigned 64-bit int, got {log_time}")
        sequence = self._sequences.get(topic, 0)
        self._writer.add_message(
            channel_id=self._channel_id(topic),
            log_time=log_time,
            data=json.dumps(data, allow_nan=False, separators=(",", ":")).encode(),
            publish_time=log_time,
            sequence=sequence % 2**32,  # the record field is 32 bits wide
        )
        self._sequences[topic] = sequence + 1

    def flush(self) -> None:
        """Put every message written so far on disk as complete chunks.

        mcap's ``Writer.flush()`` (mcap >= 1.6) ends the open chunk: it compresses it,
        writes it with its message indexes and flushes the Python buffer. It does not
        fsync, so that is done here too, to survive a power loss as well as a kill.
        Each flush ends a chunk, so flushing far more often than once per epoch costs
        compression ratio.
        """
        self._check_open()
        self._writer.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        """Write the summary and footer and close the file. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def _channel_id(self, topic: str) -> int:
        """The channel of ``topic``, registered with its schema on first use, so that a
        log only declares the topics it holds."""
        channel_id = self._channel_ids.get(topic)
        if channel_id is None:
            schema = TOPICS[topic]
            schema_id = self._writer.register_schema(
                name=schema["title"],
                encoding=SchemaEncoding.JSONSchema,
                data=json.dumps(schema).encode(),
            )
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding=MessageEncoding.JSON, schema_id=schema_id
            )
            self._channel_ids[topic] = channel_id
        return channel_id

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the log writer is closed")


# -------------------------------------------------------------------------- segments


def _first_segment(base: str | os.PathLike[str]) -> Path:
    """``base`` itself if it names an .mcap file, else ``base/rollouts.mcap``."""
    base = Path(base)
    return base if base.suffix == ".mcap" else base / ROLLOUT_LOG_NAME


def _numbered_segments(first: Path) -> list[tuple[int, Path]]:
    """Existing segments as (number, path) in order; ``first`` itself is number 0."""
    pattern = re.compile(rf"{re.escape(first.stem)}\.(\d+){re.escape(first.suffix)}")
    found = [(0, first)] if first.is_file() else []
    if first.parent.is_dir():
        for path in first.parent.iterdir():
            match = pattern.fullmatch(path.name)
            if match and path.is_file():
                found.append((int(match.group(1)), path))
    return sorted(found)


def segment_paths(base: str | os.PathLike[str]) -> list[Path]:
    """The existing segments of a rollout log, oldest first.

    ``base`` is a run directory (meaning ``run_dir/rollouts.mcap``) or the path of the
    first segment; ``rollouts.mcap`` comes first, then ``rollouts.NNN.mcap`` by number.
    """
    return [path for _, path in _numbered_segments(_first_segment(base))]


def next_segment_path(base: str | os.PathLike[str]) -> Path:
    """Where the next segment of a rollout log goes: ``base`` (a run directory or the
    first segment's path, as for ``segment_paths``) when there is no log yet, else the
    number after the highest existing segment. Without gaps in the numbering that is
    the first free name; with gaps it still sorts after every existing segment."""
    first = _first_segment(base)
    segments = _numbered_segments(first)
    if not segments:
        return first
    number = segments[-1][0] + 1
    return first.with_name(f"{first.stem}.{number:03d}{first.suffix}")


# -------------------------------------------------------------------------- reading


def read_messages(
    path_or_paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]],
    topics: Iterable[str] | None = None,
) -> Iterator[LogMessage]:
    """Messages of one MCAP file or of several in the given order, optionally only
    those of ``topics``.

    An intact file is read through its index, in log-time order (which is write order
    unless explicit out-of-order ``log_time_ns`` were given). A file cut short (killed
    writer, truncated copy) is scanned in write order up to the damage: every message
    of every complete chunk is yielded, and truncation never raises.

    Raises McapLogError, naming the path, for a missing file or one that is not MCAP;
    every path is checked here, before the first message is read.
    """
    if isinstance(path_or_paths, (str, os.PathLike)):
        paths = [Path(path_or_paths)]
    else:
        paths = [Path(path) for path in path_or_paths]
    for path in paths:
        _open_log(path).close()
    if isinstance(topics, str):
        topics = [topics]
    wanted = None if topics is None else frozenset(topics)
    return (message for path in paths for message in _read_file(path, wanted))


def read_run_log(
    run_dir: str | os.PathLike[str], topics: Iterable[str] | None = None
) -> Iterator[LogMessage]:
    """Messages of every segment of ``run_dir``'s rollout log, oldest segment first."""
    paths = segment_paths(Path(run_dir) / ROLLOUT_LOG_NAME)
    if not paths:
        raise McapLogError(f"{run_dir}: no rollout log ({ROLLOUT_LOG_NAME}) in this directory")
    return read_messages(paths, topics)


def _open_log(path: Path) -> IO[bytes]:
    """Open ``path`` for reading, after checking that it starts like an MCAP file."""
    try:
        file = open(path, "rb")
    except FileNotFoundError:
        raise McapLogError(f"{path}: no such file") from None
    except OSError as error:
        raise McapLogError(f"{path}: cannot be read ({error.strerror})") from error
    head = file.read(len(MCAP_MAGIC))
    # A file shorter than the magic but matching it is a log killed before any write.
    if not MCAP_MAGIC.startswith(head):
        file.close()
        raise McapLogError(f"{path}: not an MCAP file (it starts with {head!r})")
    file.seek(0)
    return file


def _read_file(path: Path, wanted: frozenset[str] | None) -> Iterator[LogMessage]:
    with _open_log(path) as file:
        reader = _indexed_reader(file)
        if reader is not None:
            for _, channel, message in reader.iter_messages(topics=wanted):
                yield _decode(channel.topic, message)
            return
        channels: dict[int, Channel] = {}
        for record in _scan_records(file):
            if isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                topic = channels[record.channel_id].topic
                if wanted is None or topic in wanted:
                    yield _decode(topic, record)


def _decode(topic: str, message: Message) -> LogMessage:
    return LogMessage(topic=topic, log_time_ns=message.log_time, data=json.loads(message.data))


def _indexed_reader(file: IO[bytes]) -> McapReader | None:
    """A reader using the index of ``file``, or None if the file has no readable
    footer and summary (it was cut short)."""
    size = os.fstat(file.fileno()).st_size
    if size < 2 * len(MCAP_MAGIC):
        return None
    file.seek(-len(MCAP_MAGIC), io.SEEK_END)
    if file.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return None
    file.seek(0)
    reader = make_reader(file, validate_crcs=True)
    try:
        summary = reader.get_summary()  # cached by the reader for iter_messages
    except (McapError, ValueError, struct.error):
        return None
    return reader if summary is not None else None


def _scan_records(file: IO[bytes]) -> Iterator[Schema | Channel | Message]:
    """Schema, channel and message records of the data section, in file order.

    Reads record by record and stops quietly at the first record that is cut short or
    damaged, at a message whose channel was never declared, or at the end of the data
    section. A record is only parsed once all of its bytes are present, so a partial
    chunk never yields partial messages. McapLogWriter always writes chunks, so
    records outside chunks (header, message indexes) carry nothing needed here.
    """
    size = os.fstat(file.fileno()).st_size
    file.seek(0)
    if file.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return  # shorter than the magic: killed before anything was written
    schema_ids = {0}  # schema id 0 means "no schema"
    channel_ids: set[int] = set()
    while True:
        header = file.read(_RECORD_HEADER.size)
        if len(header) < _RECORD_HEADER.size:
            return
        opcode, length = _RECORD_HEADER.unpack(header)
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            return
        # Checked before reading, so a garbage length cannot trigger a huge allocation.
        if length > size - file.tell():
            return
        body = file.read(length)
        if opcode != Opcode.CHUNK:
            continue
        try:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
            records = breakup_chunk(chunk, validate_crc=True)
        except _CHUNK_DAMAGE:
            return
        for record in records:
            if isinstance(record, Schema):
                schema_ids.add(record.id)
            elif isinstance(record, Channel):
                if record.schema_id not in schema_ids:
                    return
                channel_ids.add(record.id)
            elif record.channel_id not in channel_ids:
                return
            yield record


def recover(path: str | os.PathLike[str], out_path: str | os.PathLike[str]) -> int:
    """Rewrite the readable part of the MCAP file ``path`` as a complete, indexed MCAP
    file at ``out_path`` and return the number of messages it holds.

    Keeps every message of every complete chunk (all of them for an intact file) with
    its schema, channel, times and sequence number. The result is written to a
    temporary file and renamed into place, so ``out_path`` may be ``path`` itself and is
    never left half-written. Raises McapLogError like ``read_messages``.
    """
    path, out_path = Path(path), Path(out_path)
    with _open_log(path) as source, atomic_output(out_path) as out:
        writer = Writer(out)
        writer.start()
        # The new file numbers schemas and channels itself; map the old ids.
        schema_ids = {0: 0}
        channel_ids: dict[int, int] = {}
        count = 0
        for record in _scan_records(source):
            if isinstance(record, Schema):
                schema_ids[record.id] = writer.register_schema(
                    record.name, record.encoding, record.data
                )
            elif isinstance(record, Channel):
                channel_ids[record.id] = writer.register_channel(
                    record.topic,
                    record.message_encoding,
                    schema_ids[record.schema_id],
                    record.metadata,
                )
            else:
                writer.add_message(
                    channel_ids[record.channel_id],
                    log_time=record.log_time,
                    data=record.data,
                    publish_time=record.publish_time,
                    sequence=record.sequence,
                )
                count += 1
        writer.finish()
    return count
