"""Reading recordings, finished or not.

A finished file is read through its index (``mcap.reader.make_reader``). A file whose writer
was killed has no summary or footer; :func:`iter_records` then streams it from the start and
stops cleanly at the torn tail, so everything up to the last flushed chunk is returned.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap import records
from mcap.stream_reader import StreamReader

MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """A file that is not an MCAP recording (the message names the file and what is wrong)."""


@dataclass(frozen=True)
class Message:
    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes

    def json(self) -> Any:
        return json.loads(self.data)


def is_finished(path: Path) -> bool:
    """True when the file ends with the MCAP footer magic (its writer called ``finish()``)."""
    with open(path, "rb") as f:
        head = f.read(len(MAGIC))
        if head != MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (starts with {head!r})")
        f.seek(0, 2)
        if f.tell() < 2 * len(MAGIC):
            return False
        f.seek(-len(MAGIC), 2)
        return f.read(len(MAGIC)) == MAGIC


@dataclass
class ScanResult:
    """What a streaming read of a file found: ``torn`` when it ended inside a record."""

    messages: int = 0
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    torn: bool = False
    error: str = ""


def iter_records(path: Path, scan: ScanResult | None = None) -> Iterator[records.McapRecord]:
    """Every record (chunks opened) up to the end or the first torn/corrupt record; ``scan``
    (when given) is filled in as records go by."""
    scan = scan if scan is not None else ScanResult()
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise RecordingError(f"{path}: not an MCAP file")
        f.seek(0)
        reader = StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, records.Message):
                    scan.messages += 1
                    if scan.first_log_time_ns is None:
                        scan.first_log_time_ns = record.log_time
                    scan.last_log_time_ns = record.log_time
                yield record
                if isinstance(record, records.Footer):
                    return
        except Exception as err:
            # EndOfFile (an McapError) for a torn tail; CRC, length-limit or decompression
            # errors for garbage after it. Either way the readable part has been yielded.
            scan.torn = True
            scan.error = f"{type(err).__name__}: {err}" if str(err) else type(err).__name__


def iter_messages(path: Path, topics: set[str] | None = None, scan: ScanResult | None = None
                  ) -> Iterator[Message]:
    """The messages of a recording in file order (the recorder writes them in time order)."""
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    for record in iter_records(path, scan):
        if isinstance(record, records.Schema):
            schemas[record.id] = record.name
        elif isinstance(record, records.Channel):
            channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
        elif isinstance(record, records.Message):
            topic, schema = channels.get(record.channel_id, ("", ""))
            if topics is None or topic in topics:
                yield Message(topic, schema, record.log_time, record.publish_time, record.data)
