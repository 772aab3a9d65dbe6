"""Start-up recovery of recordings: a file left by a killed daemon has no index or footer
(Foxglove and ``make_reader`` refuse it) but every chunk flushed before the kill is intact.

:func:`prepare_path` runs before the recorder opens its file: an existing file at the path is
moved aside to ``<stem>.<k><suffix>`` (nothing is overwritten), and if its writer never
finished it is rewritten there as a finished file with every message that could be read
(:func:`repair`). The report says what was found, for the log and the new recording's /log.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap import records
from mcap.writer import Writer

from daemon.recording.reader import RecordingError, ScanResult, is_finished, iter_records


@dataclass(frozen=True)
class RecoveryReport:
    original: Path
    moved_to: Path
    was_finished: bool
    scan: ScanResult | None  # only for an unfinished file

    def summary(self) -> str:
        if self.was_finished:
            return f"previous recording {self.original} moved to {self.moved_to}"
        s = self.scan
        assert s is not None
        span = ""
        if s.first_log_time_ns is not None and s.last_log_time_ns is not None:
            span = f" covering {(s.last_log_time_ns - s.first_log_time_ns) / 1e9:.1f} s"
        return (f"previous recording {self.original} was not finished (daemon killed?): recovered "
                f"{s.messages} messages{span} up to its last flush into {self.moved_to}")


def aside_path(path: Path) -> Path:
    for k in range(1, 100_000):
        candidate = path.with_name(f"{path.stem}.{k}{path.suffix}")
        if not candidate.exists():
            return candidate
    raise RecordingError(f"{path}: no free name to move the previous recording to")


def repair(src: Path, dst: Path) -> ScanResult:
    """Write ``dst`` as a finished MCAP with every readable record of ``src``."""
    scan = ScanResult()
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    with open(dst, "xb") as out:
        writer = Writer(out)
        writer.start(profile="", library="microrig recovery")
        for rec in iter_records(src, scan):
            if isinstance(rec, records.Schema):
                schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, records.Channel):
                channel_ids[rec.id] = writer.register_channel(
                    rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0), dict(rec.metadata))
            elif isinstance(rec, records.Message) and rec.channel_id in channel_ids:
                writer.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data, rec.publish_time,
                                   rec.sequence)
            elif isinstance(rec, records.Metadata):
                writer.add_metadata(rec.name, dict(rec.metadata))
        writer.add_metadata("microrig.recovery", {
            "source": str(src), "messages": str(scan.messages), "torn": str(scan.torn), "error": scan.error,
        })
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    return scan


def prepare_path(path: Path) -> RecoveryReport | None:
    """Make ``path`` free for a new recording; see the module docstring."""
    path = Path(path)
    if not path.exists():
        return None
    if not path.is_file():
        raise RecordingError(f"{path}: exists and is not a file")
    finished = is_finished(path)  # raises RecordingError for a file that is not MCAP at all
    target = aside_path(path)
    if finished:
        os.replace(path, target)
        return RecoveryReport(path, target, True, None)
    partial = target.with_name(target.name + ".partial")
    os.replace(path, partial)
    tmp = target.with_name(target.name + ".tmp")
    scan = repair(partial, tmp)
    os.replace(tmp, target)
    os.unlink(partial)  # everything readable is in target; the torn tail was unreadable
    return RecoveryReport(path, target, False, scan)
