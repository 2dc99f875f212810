"""Reading session recordings: tolerant of crashed, truncated and corrupted files.

Messages are read record by record in file order (the recorder writes in time order), so a file
without its summary (the recorder was killed) reads as far as its last complete chunk; where a
file ends inside a record or a chunk fails its CRC, reading stops there, ``problem`` says what and
where, and everything before it has been read. A file that is not MCAP at all is an InputError.
"""
from __future__ import annotations

import json
import logging
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, NamedTuple

from tracker.errors import InputError

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"


class RecordedMessage(NamedTuple):
    topic: str
    schema: str
    log_time: int  # ns
    sequence: int
    data: bytes


def continuation_files(path: Path) -> list[Path]:
    """``path`` and the files its recorder rolled over into (``NAME_001.mcap``, ...), in order."""
    out = [path]
    pat = re.compile(re.escape(path.stem) + r"_(\d{3})" + re.escape(path.suffix) + "$")
    more = sorted((int(m.group(1)), p) for p in path.parent.glob(f"{path.stem}_*{path.suffix}")
                  if (m := pat.match(p.name)))
    return out + [p for _, p in more]


def check_mcap(path: str | Path) -> Path:
    """The path of a readable file that starts like an MCAP file, else an InputError naming it."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such recording")
    with open(p, "rb") as f:
        head = f.read(len(MAGIC))
    if len(head) == 0:
        raise InputError(f"{p}: the file is empty")
    if head != MAGIC:
        raise InputError(f"{p}: not an MCAP file (it does not start with the MCAP magic bytes)")
    return p


@dataclass
class ReadReport:
    """What a read got: message counts per topic, and the problem that stopped it, if any."""

    path: str
    messages: int = 0
    chunks: int = 0
    counts: dict = field(default_factory=dict)
    problem: str = ""
    complete: bool = False  # the file ended with its footer
    bytes_read: int = 0


class Recording:
    """One MCAP file, read tolerantly (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = check_mcap(path)
        self.report = ReadReport(str(self.path))
        self.metadata: dict[str, dict] = {}

    def records(self) -> Iterator:
        """The file's records in order (chunks opened into their messages), stopping cleanly at the
        first broken record; ``report.problem`` then says what happened."""
        from mcap.records import Chunk, Footer
        from mcap.stream_reader import StreamReader, breakup_chunk

        rep = self.report
        with open(self.path, "rb") as f:
            reader = StreamReader(f, skip_magic=False, emit_chunks=True, validate_crcs=True,
                                  record_size_limit=1 << 32)
            it = iter(reader.records)
            while True:
                pos = f.tell()
                try:
                    rec = next(it)
                    inner = list(breakup_chunk(rec, validate_crc=True)) if isinstance(rec, Chunk) else None
                except StopIteration:
                    break
                except Exception as e:  # noqa: BLE001 - any broken record ends the read, reported
                    size = self.path.stat().st_size
                    what = "ends inside a record" if f.tell() >= size else f"{type(e).__name__}: {e}"
                    rep.problem = (f"{self.path}: the file {what} after byte {pos} of {size} "
                                   f"(the recorder did not finish it: crashed, killed or still writing); "
                                   f"read {rep.messages} messages in {rep.chunks} complete chunks before it")
                    log.warning("%s", rep.problem)
                    break
                rep.bytes_read = f.tell()
                if inner is not None:
                    rep.chunks += 1
                    yield from inner
                else:
                    if isinstance(rec, Footer):
                        rep.complete = True
                    yield rec

    def messages(self, topics: set[str] | None = None) -> Iterator[RecordedMessage]:
        from mcap.records import Channel, Message, Metadata, Schema

        schemas: dict[int, str] = {}
        channels: dict[int, tuple[str, int]] = {}
        rep = self.report
        for rec in self.records():
            if isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                rep.messages += 1
                rep.counts[ch[0]] = rep.counts.get(ch[0], 0) + 1
                if topics is None or ch[0] in topics:
                    yield RecordedMessage(ch[0], schemas.get(ch[1], ""), rec.log_time, rec.sequence, rec.data)
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec.name
            elif isinstance(rec, Channel):
                channels[rec.id] = (rec.topic, rec.schema_id)
            elif isinstance(rec, Metadata):
                self.metadata[rec.name] = decode_metadata(rec.metadata)

    def leading_metadata(self) -> dict[str, dict]:
        """The metadata records before the file's first message (the recorder writes its metadata
        first): name → dict, without reading the rest of the file."""
        from mcap.records import Message, Metadata

        out: dict[str, dict] = {}
        for rec in self.records():
            if isinstance(rec, Message):
                break
            if isinstance(rec, Metadata):
                out[rec.name] = decode_metadata(rec.metadata)
        return out

    def read_all(self, topics: set[str] | None = None) -> list[RecordedMessage]:
        return list(self.messages(topics))


def decode_metadata(data: dict[str, str]) -> dict:
    out = {}
    for k, v in data.items():
        try:
            out[k] = json.loads(v)
        except (json.JSONDecodeError, TypeError):
            out[k] = v
    return out


def recording_info(path: str | Path) -> dict:
    """Topics, counts, duration and rates of a recording (and its rolled-over continuation files)."""
    files = continuation_files(check_mcap(path))
    topics: dict[str, dict] = {}
    problems, metadata, chunks, messages, size = [], {}, 0, 0, 0
    for p in files:
        rec = Recording(p)
        for m in rec.messages():
            d = topics.setdefault(m.topic, {"schema": m.schema, "count": 0, "first_ns": m.log_time, "last_ns": m.log_time})
            d["count"] += 1
            d["first_ns"] = min(d["first_ns"], m.log_time)
            d["last_ns"] = max(d["last_ns"], m.log_time)
        chunks += rec.report.chunks
        messages += rec.report.messages
        size += p.stat().st_size
        metadata.update(rec.metadata)
        if rec.report.problem:
            problems.append(rec.report.problem)
        elif not rec.report.complete:
            problems.append(f"{p}: no footer")
    duration = 0.0
    if topics:
        duration = (max(d["last_ns"] for d in topics.values()) - min(d["first_ns"] for d in topics.values())) / 1e9
    for d in topics.values():
        span = (d["last_ns"] - d["first_ns"]) / 1e9
        d["rate_hz"] = round((d["count"] - 1) / span, 2) if d["count"] > 1 and span > 0 else None
        del d["first_ns"], d["last_ns"]
    return {"files": [str(p) for p in files], "bytes": size, "messages": messages, "chunks": chunks,
            "duration_s": round(duration, 3), "topics": dict(sorted(topics.items())),
            "metadata": sorted(metadata), "complete": not problems, "problems": problems}


def recover(src: str | Path, out: str | Path, compression: str = "lz4") -> ReadReport:
    """Every complete chunk of ``src`` (schemas, channels, messages, metadata) into a finished file
    ``out`` that any MCAP reader opens."""
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.writer import Writer

    from .mcap_schema import compression_type

    src = check_mcap(src)
    out = Path(out)
    if out.resolve() == src.resolve():
        raise InputError(f"{out}: recover writes a new file; give another --out")
    rec = Recording(src)
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    pending_channels: dict[int, Channel] = {}
    with open(out, "wb") as f:
        w = Writer(f, compression=compression_type(compression))
        w.start(profile="", library="teleop-recover")
        for r in rec.records():
            if isinstance(r, Schema):
                if r.id not in schema_ids:
                    schema_ids[r.id] = w.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, Channel):
                pending_channels[r.id] = r
            elif isinstance(r, Message):
                cid = channel_ids.get(r.channel_id)
                if cid is None:
                    c = pending_channels.get(r.channel_id)
                    if c is None:
                        continue
                    cid = channel_ids[r.channel_id] = w.register_channel(
                        c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
                topic = pending_channels[r.channel_id].topic
                rec.report.counts[topic] = rec.report.counts.get(topic, 0) + 1
                rec.report.messages += 1
                w.add_message(cid, r.log_time, r.data, r.publish_time, r.sequence)
            elif isinstance(r, Metadata):
                w.add_metadata(r.name, r.metadata)
            elif isinstance(r, Attachment):
                w.add_attachment(r.log_time, r.create_time, r.name, r.media_type, r.data)
        w.finish()
    return rec.report
