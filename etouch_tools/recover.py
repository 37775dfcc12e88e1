"""Rebuild a valid, indexed session file from a truncated or damaged one.

The input is walked record by record in file order (`session.mcap_io.McapFile` with resync):
every chunk whose CRC checks out is kept; damaged chunks are skipped and counted; when the
record framing itself is damaged, the walk resynchronises on the next well-formed chunk.
Schemas and channels are taken from wherever they survive (top level, inside chunks, or the
summary); ids are kept. A whole, valid file comes out with every record (an empty one too).
The input is only ever read.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Message

from etouch_tools import __version__
from etouch_tools.errors import CorruptRecordingError, InvalidDataError
from etouch_tools.outpath import output_file
from etouch_tools.session.atomic import atomic_path, check_new_output
from etouch_tools.session.mcap_io import MAGIC, McapDamage, McapFile, Msg
from etouch_tools.session.mcap_out import IndexedWriter


@dataclass
class RecoverReport:
    source: Path
    output: Path
    messages: dict[str, int] = field(default_factory=dict)  # topic -> messages kept
    chunks_kept: int = 0
    chunks_damaged: int = 0
    resyncs: int = 0  # times the record framing was lost and found again
    bytes_skipped: int = 0  # damaged or unreadable bytes, the cut-off tail included
    orphan_messages: int = 0  # messages whose channel definition was lost
    metadata: int = 0
    attachments: int = 0
    complete: bool = False  # the input ended with its footer and closing magic
    problems: list[str] = field(default_factory=list)

    @property
    def data_lost(self) -> bool:
        """True unless the input was whole: every record read and nothing damaged."""
        return not self.complete or self.chunks_damaged > 0 or self.orphan_messages > 0 or self.bytes_skipped > 0

    @property
    def messages_kept(self) -> int:
        return sum(self.messages.values())


def recover(source: Path | str, output: Path | str, *, overwrite: bool = False) -> RecoverReport:
    """Copy every intact record of `source` into a fresh, indexed `output` (temp file + rename).

    `output` naming a directory (existing, or with a trailing `/`): NAME.recovered.mcap inside it."""
    source = Path(source)
    output = output_file(output, default_output(source).name)
    _check_paths(source, output, overwrite=overwrite)
    report = RecoverReport(source, output)
    with open(source, "rb") as f:
        head = f.read(len(MAGIC))
    if not head:
        raise CorruptRecordingError(f"{source}: empty file")
    if head != MAGIC:
        raise CorruptRecordingError(f"{source}: not an MCAP file")
    with atomic_path(output, overwrite=overwrite) as partial:
        with McapFile(source, resync=True) as mf, open(partial, "wb") as out:
            kept = _collect(mf, report)
            if not kept and not mf.channels and not mf.metadata and not mf.attachments and report.data_lost:
                raise CorruptRecordingError(f"{source}: nothing recoverable ({'; '.join(report.problems) or 'no records'})")
            _write(mf, kept, out, report)
    return report


def default_output(source: Path) -> Path:
    """NAME.mcap -> NAME.recovered.mcap next to it."""
    stem = source.name[: -len(".mcap")] if source.name.endswith(".mcap") else source.stem
    return source.with_name(f"{stem}.recovered.mcap")


def _check_paths(source: Path, output: Path, *, overwrite: bool) -> None:
    if not source.is_file():
        raise CorruptRecordingError(f"{source}: no such file")
    if output.exists():
        if output.resolve() == source.resolve() or os.path.samefile(output, source):
            raise InvalidDataError(f"{output}: is the input; recover never writes over its input")
    check_new_output(output, overwrite=overwrite)


def _collect(mf: McapFile, report: RecoverReport) -> list[Msg]:
    """Every message of the intact chunks and the top level, in file order; chunk schemas/channels learnt."""
    report.complete = mf.data_ended and mf.stopped_at is None and mf.buf[mf.size - len(MAGIC):] == MAGIC
    report.resyncs, report.bytes_skipped = mf.resyncs, mf.bytes_skipped
    report.problems.extend(p for p in mf.problems if "no footer" not in p or not report.complete)
    events: list[tuple[int, list[Msg]]] = [(pos, [m]) for (pos, _l), m in zip(mf.loose, mf.loose_messages(None))]
    for ref in mf.chunks:
        try:
            data = mf.chunk_records(ref)
            msgs = mf.chunk_messages(ref, data, None)
            mf.learn_definitions(data)
        except (McapDamage, ValueError) as exc:
            report.chunks_damaged += 1
            report.problems.append(f"chunk {ref.start_ns}-{ref.end_ns} ns damaged, skipped ({exc})")
            continue
        report.chunks_kept += 1
        events.append((ref.offset, msgs))
    events.sort(key=lambda e: e[0])
    return [m for _pos, msgs in events for m in msgs]


def _write(mf: McapFile, kept: list[Msg], out, report: RecoverReport) -> None:
    w = IndexedWriter(out)
    profile = mf.header.profile if mf.header is not None else ""
    w.start(profile, f"etouch-tools {__version__} recover")
    usable = {cid: ch for cid, ch in mf.channels.items() if ch.schema_id == 0 or ch.schema_id in mf.schemas}
    for sid in sorted({ch.schema_id for ch in usable.values()} - {0}):
        w.add_schema(mf.schemas[sid])
    for cid in sorted(usable):
        w.add_channel(usable[cid])
    for m in kept:
        ch = usable.get(m.channel_id)
        if ch is None:
            report.orphan_messages += 1
            continue
        w.add_message(Message(channel_id=m.channel_id, sequence=m.sequence, log_time=m.log_time,
                              publish_time=m.publish_time, data=bytes(m.data)))
        report.messages[ch.topic] = report.messages.get(ch.topic, 0) + 1
    if report.orphan_messages:
        report.problems.append(f"{report.orphan_messages} messages on channels whose definition was lost")
    for meta in mf.metadata:
        w.add_metadata(meta.name, dict(meta.metadata))
        report.metadata += 1
    for pos, length in mf.attachments:
        w.add_attachment(mf.attachment(pos, length))
        report.attachments += 1
    w.finish()
