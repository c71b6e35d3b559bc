"""hilo recordings: MCAP files with hilo's protobuf schemas, which Foxglove opens as they are.

Layout of a file written here:
- one channel per (key, Zenoh encoding); topic = the key; channel metadata `zenoh_encoding` holds the
  sample's Zenoh encoding, so a replay republishes exactly what was received;
- samples whose encoding names a known hilo type: schema encoding "protobuf" (a FileDescriptorSet
  with all dependencies, as Foxglove wants it), message encoding "protobuf";
- any other sample (an unknown protobuf type, text, JSON, bare bytes) is kept on a schemaless channel
  (schema id 0) whose message encoding is "json" or "cbor" where the encoding says so, else the Zenoh
  encoding string itself: nothing received is thrown away, and no tool pretends to know its type;
- log_time = receive time (or the caller's), publish_time = header.publish_stamp_ns where the payload
  has a hilo header, else log_time; the MCAP sequence is the header's seq (mod 2^32);
- zstd chunks, closed by size and at least every `flush_period_s`, so a writer killed with SIGKILL
  loses at most that much: `iter_messages` reads a file sequentially and stops cleanly at a
  truncated tail, and `repair` rewrites such a file whole, with summary and indexes (keeping the
  original beside it as FILE.bak).

Imports nothing of Zenoh unless a key filter is used (key expressions follow Zenoh's rules)."""

from __future__ import annotations

import logging
import os
import shutil
import stat
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple

from google.protobuf.message import DecodeError, Message
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.summary import Summary
from mcap.writer import CompressionType
from mcap.writer import Writer as _RawWriter
from mcap_protobuf.schema import build_file_descriptor_set

from hilo.core import messages as m

log = logging.getLogger(__name__)

#: Channel metadata key holding the Zenoh encoding of the channel's samples.
META_ZENOH_ENCODING = "zenoh_encoding"
SCHEMA_ENCODING = "protobuf"
MESSAGE_ENCODING = "protobuf"
LIBRARY = "hilo"
#: Zenoh encodings of schemaless channels that have a well-known MCAP message encoding.
_WELL_KNOWN = {"application/json": "json", "text/json": "json", "application/cbor": "cbor"}
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class NotMcapError(ValueError):
    """A file of which not even the MCAP magic and first record could be read: it is not a recording."""


class RecordedMessage(NamedTuple):
    key: str
    encoding: str
    payload: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass
class Entry:
    """One message with the records it depends on (what a replay needs to decode and republish)."""

    key: str
    encoding: str
    payload: bytes
    log_time_ns: int
    publish_time_ns: int
    channel: Channel
    schema: Schema | None


def header_of(payload: bytes) -> m.Header | None:
    """The hilo header of a payload, read from its first field alone (every hilo message has
    `Header header = 1`, and protobuf writes fields in number order): a few µs, not a full decode.
    None when the payload does not start with a length-delimited field 1 or it does not parse."""
    n = len(payload)
    if n < 2 or payload[0] != 0x0A:
        return None
    length = 0
    shift = 0
    i = 1
    while True:
        if i >= n or i > 10:
            return None
        b = payload[i]
        length |= (b & 0x7F) << shift
        i += 1
        if b < 0x80:
            break
        shift += 7
    if i + length > n:
        return None
    try:
        return m.Header.FromString(payload[i : i + length])
    except (DecodeError, RuntimeError, ValueError):
        return None


def schemaless_message_encoding(encoding: str) -> str:
    base = encoding.split(";", 1)[0]
    return _WELL_KNOWN.get(base, encoding or "zenoh/bytes")


def zenoh_encoding_of(channel: Channel, schema: Schema | None) -> str:
    """The Zenoh encoding to republish a channel's messages with."""
    enc = channel.metadata.get(META_ZENOH_ENCODING) if channel.metadata else None
    if enc:
        return enc
    if schema is not None and schema.encoding == SCHEMA_ENCODING:
        return m.ENCODING_PREFIX + schema.name
    return channel.message_encoding


# -- writing ------------------------------------------------------------------------------------


class McapWriter:
    """Writes hilo samples (raw bytes with their Zenoh encoding, or protobuf messages) to MCAP.

    Not thread-safe: one thread writes (the recorder's writer thread, or an offline converter).
    Write messages in log-time order; `hilo play` replays in file order."""

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = 1 << 20,
        compression: str = "zstd",
        flush_period_s: float | None = None,
        metadata: dict[str, str] | None = None,
        library: str = LIBRARY,
        overwrite: bool = True,
    ):
        """overwrite=False: FileExistsError where path exists (created exclusively, no race)."""
        self.path = Path(path)
        self._file: IO[bytes] = open(self.path, "wb" if overwrite else "xb")  # noqa: SIM115 (closed in close())
        self._w = _RawWriter(
            self._file, chunk_size=chunk_size, compression=_COMPRESSION[compression], enable_crcs=True
        )
        self._w.start(profile="", library=library)
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self.flush_period_s = flush_period_s
        self._last_flush = time.monotonic()
        self.message_count = 0
        self.bytes_written = 0
        self._closed = False
        if metadata:
            self._w.add_metadata("hilo", {str(k): str(v) for k, v in metadata.items()})

    def _schema_id(self, type_name: str) -> int:
        sid = self._schemas.get(type_name)
        if sid is None:
            fds = build_file_descriptor_set(m.TYPES_BY_NAME[type_name])
            sid = self._w.register_schema(type_name, SCHEMA_ENCODING, fds.SerializeToString())
            self._schemas[type_name] = sid
        return sid

    def _channel_id(self, key: str, encoding: str) -> int:
        cid = self._channels.get((key, encoding))
        if cid is None:
            name = m.type_name_from_encoding(encoding)
            meta = {META_ZENOH_ENCODING: encoding}
            if name in m.TYPES_BY_NAME:
                cid = self._w.register_channel(key, MESSAGE_ENCODING, self._schema_id(name), meta)
            else:
                cid = self._w.register_channel(key, schemaless_message_encoding(encoding), 0, meta)
                log.info(
                    "%s: encoding %r names no hilo type; recorded on a schemaless channel", key, encoding
                )
            self._channels[(key, encoding)] = cid
        return cid

    def write(
        self,
        key: str,
        payload: bytes,
        encoding: str,
        log_time_ns: int,
        publish_time_ns: int | None = None,
    ) -> None:
        """One sample as received: its bytes are stored untouched."""
        cid = self._channel_id(key, encoding)
        seq = 0
        if encoding.startswith(m.ENCODING_PREFIX):
            h = header_of(payload)
            if h is not None:
                seq = h.seq & 0xFFFFFFFF
                if publish_time_ns is None and h.publish_stamp_ns > 0:
                    publish_time_ns = h.publish_stamp_ns
        if publish_time_ns is None:
            publish_time_ns = log_time_ns
        self._w.add_message(cid, log_time_ns, payload, publish_time_ns, seq)
        self.message_count += 1
        self.bytes_written += len(payload)
        if self.flush_period_s is not None:
            self.maybe_flush()

    def write_message(
        self,
        key: str,
        msg: Message,
        log_time_ns: int | None = None,
        publish_time_ns: int | None = None,
    ) -> None:
        """A protobuf message; log time defaults to its header's publish (else source) stamp."""
        if log_time_ns is None:
            h = msg.header
            log_time_ns = h.publish_stamp_ns or h.source_stamp_ns or m.now_ns()
        self.write(key, msg.SerializeToString(), m.encoding_of(type(msg)), log_time_ns, publish_time_ns)

    def maybe_flush(self, now: float | None = None) -> bool:
        """Close the open chunk if flush_period_s has passed since the last flush."""
        if self.flush_period_s is None:
            return False
        now = time.monotonic() if now is None else now
        if now - self._last_flush < self.flush_period_s:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (readable after a SIGKILL)."""
        self._w.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write summary, indexes and footer; the file is complete."""
        if self._closed:
            return
        self._closed = True
        try:
            self._w.finish()
        finally:
            self._file.close()

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- reading ------------------------------------------------------------------------------------


@dataclass
class ReadResult:
    """How a sequential read ended: `complete` once the footer was read, else `error` says where the
    readable part stopped (a truncated or corrupt tail). `started`: the magic and the first record
    were read, i.e. the file is MCAP at all (a text file, an empty file are not)."""

    complete: bool = False
    error: str = ""
    records: int = 0
    started: bool = False


def iter_records(path: str | Path, result: ReadResult | None = None) -> Iterator[Any]:
    """Schema, Channel, Message, Metadata and Attachment records in file order, from the chunks too.

    Tolerates a truncated or corrupt tail: stops at the last whole chunk (its CRC checked) and
    notes why in `result`. OSError (no such file, a directory) is raised as it is."""
    with open(path, "rb") as f:
        yield from _iter_records_from(f, result)


class _StreamReader(StreamReader):
    """mcap's stream reader with the message indexes skipped unread: `hilo play` at rate 1 reads the
    file as it sends, and the index after each chunk (~2,000 entries at a few kHz) parsed entry by
    entry in Python held the next message back by a few ms."""

    def _read_record(self, opcode: int, length: int):
        if opcode == Opcode.MESSAGE_INDEX:
            self._stream.read(length)
            return None
        return super()._read_record(opcode, length)


def _chunk_records(stream, length: int) -> Iterator[Any]:
    """The records of a decompressed, checked chunk, parsed one at a time as they are asked for: parsed
    whole when the chunk was reached (mcap's breakup_chunk), its first message went out 6-15 ms late
    at rate 1 for a chunk of ~2,000 messages, past the 5 ms the replay keeps to."""
    while stream.count < length:
        opcode = stream.read1()
        n = stream.read8()
        if opcode == Opcode.MESSAGE:
            yield McapMessage.read(stream, n)
        elif opcode == Opcode.CHANNEL:
            yield Channel.read(stream)
        elif opcode == Opcode.SCHEMA:
            yield Schema.read(stream)
        else:
            stream.read(n)


def _iter_records_from(f: IO[bytes], result: ReadResult | None = None) -> Iterator[Any]:
    result = result if result is not None else ReadResult()
    reader = _StreamReader(f, emit_chunks=True, validate_crcs=False)
    it = reader.records
    while True:
        try:
            rec = next(it)
        except StopIteration:
            result.complete = reader._footer is not None  # noqa: SLF001 (no public accessor)
            return
        except Exception as e:  # truncated tail: EndOfFile, struct.error, bad magic, ...
            result.error = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
            return
        result.started = True
        if isinstance(rec, Chunk):
            try:  # decompressed and its CRC checked whole, before any of its records is given out
                stream, length = get_chunk_data_stream(rec, validate_crc=True)
            except Exception as e:  # a chunk cut short or damaged: nothing after it is trusted
                result.error = f"bad chunk: {type(e).__name__}: {e}"
                return
            inner = _chunk_records(stream, length)
            while True:
                try:
                    r = next(inner)
                except StopIteration:
                    break
                except Exception as e:  # a record that does not parse: nothing after it is trusted
                    result.error = f"bad chunk: {type(e).__name__}: {e}"
                    return
                result.records += 1
                yield r
        elif isinstance(rec, Schema | Channel | McapMessage | Metadata | Attachment):
            result.records += 1
            yield rec


def not_mcap(path: str | Path, result: ReadResult) -> NotMcapError:
    """The error for a read that did not get past the magic and first record (`result.started` False)."""
    if result.error.startswith("InvalidMagic"):
        why = "it does not start with MCAP's magic bytes"
    elif result.error.startswith("EndOfFile") or not result.error:
        why = "it ends before its first record"
    else:
        why = result.error
    return NotMcapError(f"{path} is not an MCAP file: {why}")


def check_mcap(path: str | Path) -> None:
    """Raise NotMcapError unless the file starts with MCAP's magic and a readable first record (a
    file cut short after that passes: it plays and repairs up to its last whole chunk); OSError
    where it cannot be opened (no such file, a directory, no permission)."""
    result = ReadResult()
    with open(path, "rb") as f:
        for _ in _iter_records_from(f, result):
            break
    if not result.started:
        raise not_mcap(path, result)


def _key_filter(keys: str | Iterable[str] | None):
    if keys is None:
        return None
    exprs = [keys] if isinstance(keys, str) else list(keys)
    if not exprs:
        return None
    from hilo.core.bus import keyexpr_intersects  # only with a filter: plain reads need no Zenoh

    cache: dict[str, bool] = {}

    def match(key: str) -> bool:
        ok = cache.get(key)
        if ok is None:
            ok = cache[key] = any(keyexpr_intersects(e, key) for e in exprs)
        return ok

    return match


def iter_entries(
    path: str | Path, keys: str | Iterable[str] | None = None, result: ReadResult | None = None
) -> Iterator[Entry]:
    """Messages in file order with their channel and schema; `keys`: key expression(s) to keep."""
    match = _key_filter(keys)
    schemas: dict[int, Schema] = {}
    channels: dict[int, tuple[Channel, Schema | None, str, bool]] = {}
    for rec in iter_records(path, result):
        if isinstance(rec, McapMessage):
            ch = channels.get(rec.channel_id)
            if ch is None:
                log.warning("%s: message on unknown channel %d skipped", path, rec.channel_id)
                continue
            channel, schema, enc, keep = ch
            if keep:
                yield Entry(channel.topic, enc, rec.data, rec.log_time, rec.publish_time, channel, schema)
        elif isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            schema = schemas.get(rec.schema_id) if rec.schema_id else None
            keep = match is None or match(rec.topic)
            channels[rec.id] = (rec, schema, zenoh_encoding_of(rec, schema), keep)


def iter_messages(path: str | Path, keys: str | Iterable[str] | None = None) -> Iterator[RecordedMessage]:
    """(key, encoding, payload, log_time_ns, publish_time_ns) in file order, up to a truncated tail."""
    for e in iter_entries(path, keys):
        yield RecordedMessage(e.key, e.encoding, e.payload, e.log_time_ns, e.publish_time_ns)


def read_summary(path: str | Path) -> Summary | None:
    """The summary section of a complete file (statistics, channels, chunk indexes), else None."""
    try:
        with open(path, "rb") as f:
            return SeekingReader(f).get_summary()
    except Exception:  # a file cut short has no footer to find the summary with
        return None


@dataclass
class FileInfo:
    complete: bool
    message_count: int
    channels: dict[str, str] = field(default_factory=dict)  # key -> encoding
    start_ns: int = 0
    end_ns: int = 0


def info(path: str | Path) -> FileInfo:
    """What a file holds: from its summary when complete, else by reading it through."""
    s = read_summary(path)
    if s is not None and s.statistics is not None:
        chans = {c.topic: zenoh_encoding_of(c, s.schemas.get(c.schema_id)) for c in s.channels.values()}
        st = s.statistics
        return FileInfo(True, st.message_count, chans, st.message_start_time, st.message_end_time)
    fi = FileInfo(False, 0)
    for e in iter_entries(path):
        if fi.message_count == 0:
            fi.start_ns = e.log_time_ns
        fi.message_count += 1
        fi.start_ns = min(fi.start_ns, e.log_time_ns)
        fi.end_ns = max(fi.end_ns, e.log_time_ns)
        fi.channels.setdefault(e.key, e.encoding)
    return fi


def _backup(src: Path) -> Path:
    """A copy of src under the first free name of FILE.bak, FILE.bak.1, ... (never over an older
    backup): a hard link where the file system has them, else a copy."""
    for i in range(1000):
        bak = src.with_name(src.name + ".bak" + (f".{i}" if i else ""))
        try:
            os.link(src, bak)
            return bak
        except FileExistsError:
            continue
        except OSError:  # no hard links here: copy, created exclusively
            try:
                with open(src, "rb") as fi, open(bak, "xb") as fo:
                    shutil.copyfileobj(fi, fo)
                return bak
            except FileExistsError:
                continue
    raise OSError(f"no free backup name for {src} ({src.name}.bak ... .bak.999 all exist)")


def repair(src: str | Path, dst: str | Path | None = None, chunk_size: int = 1 << 20) -> dict[str, Any]:
    """Rewrite a (possibly truncated) recording whole: every readable record, in order, with a valid
    summary and indexes, into dst, or in place when dst is None: through a temporary file and an
    atomic rename, the original kept as FILE.bak (see `_backup`). In place, a file that was already
    complete is left as it is.

    Raises NotMcapError where not even the first record could be read (nothing is written, nothing
    replaced), OSError where src cannot be opened (before anything is created)."""
    src = Path(src)
    in_place = dst is None or Path(dst).resolve() == src.resolve()
    target = src if in_place else Path(dst)
    result = ReadResult()
    n_msgs = 0
    channel_ids: dict[int, int] = {}
    with open(src, "rb") as fin:  # first: a missing or unreadable source creates nothing
        fd, tmp_name = tempfile.mkstemp(prefix=target.name + ".", suffix=".repair.tmp", dir=target.parent)
        tmp = Path(tmp_name)
        try:
            os.chmod(tmp, stat.S_IMODE(os.fstat(fin.fileno()).st_mode))  # mkstemp's is 0600
            with os.fdopen(fd, "wb") as f:
                w = _RawWriter(f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
                w.start(profile="", library=LIBRARY + " repair")
                schema_ids: dict[int, int] = {}
                for rec in _iter_records_from(fin, result):
                    if isinstance(rec, McapMessage):
                        cid = channel_ids.get(rec.channel_id)
                        if cid is None:
                            continue
                        w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                        n_msgs += 1
                    elif isinstance(rec, Schema):
                        if rec.id not in schema_ids:
                            schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                    elif isinstance(rec, Channel):
                        if rec.id not in channel_ids:
                            sid = schema_ids.get(rec.schema_id, 0) if rec.schema_id else 0
                            channel_ids[rec.id] = w.register_channel(
                                rec.topic, rec.message_encoding, sid, dict(rec.metadata)
                            )
                    elif isinstance(rec, Metadata):
                        w.add_metadata(rec.name, dict(rec.metadata))
                    elif isinstance(rec, Attachment):
                        w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
                w.finish()
                f.flush()
                os.fsync(f.fileno())
            if not result.started:
                raise not_mcap(src, result)
            backup = None
            replaced = not (in_place and result.complete)
            if replaced:
                if in_place:
                    backup = _backup(src)
                os.replace(tmp, target)
        finally:
            tmp.unlink(missing_ok=True)  # gone by now where it replaced the target
    return {
        "path": str(target),
        "messages": n_msgs,
        "channels": len(channel_ids),
        "was_complete": result.complete,
        "tail": result.error,
        "replaced": replaced,
        "backup": str(backup) if backup is not None else None,
    }
