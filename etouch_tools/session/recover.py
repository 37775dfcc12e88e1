"""Rebuild a valid, indexed session file from a truncated or damaged one.

The input is walked record by record in file order (`session.mcap_io.McapFile` with resync):
every chunk whose CRC checks out is kept; damaged chunks are skipped and counted; when the
record framing itself is damaged, the walk resynchronises on the next well-formed chunk.
Schemas and channels are taken from wherever they survive (top level, inside chunks, or the
summary); ids are kept. A whole, valid file comes out with every record (an empty one too).
The copy is the one rewriter's (`session.rewrite`, in salvage mode: every chunk opened, checked
and re-chunked). The input is only ever read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from etouch_tools.errors import CorruptRecordingError, InvalidDataError
from etouch_tools.outpath import RECOVERED_TAG, derived_output, is_input, output_file
from etouch_tools.session.atomic import atomic_path, check_new_output
from etouch_tools.session.mcap_io import MAGIC, McapFile
from etouch_tools.session.mcap_out import SESSION_ZSTD_LEVEL
from etouch_tools.session.rewrite import Rewriter, RewriteRules, RewriteStats

# nothing dropped; every chunk re-chunked: frames mostly, so the session files' compression
RECOVER_RULES = RewriteRules(tool="recover", salvage=True, profile="", zstd_level=SESSION_ZSTD_LEVEL)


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
    with atomic_path(output, overwrite=overwrite) as tmp:
        with McapFile(source, resync=True) as mf, open(tmp, "wb") as out:
            _walked(mf, report)
            rewriter = Rewriter(mf, out, rules=RECOVER_RULES)
            _counted(rewriter, rewriter.run(lambda _out: None), mf, report)
            if not report.messages_kept and not report.orphan_messages and not mf.channels and not mf.metadata and not mf.attachments and report.data_lost:
                raise CorruptRecordingError(f"{source}: nothing recoverable ({'; '.join(report.problems) or 'no records'})")
    return report


def default_output(source: Path) -> Path:
    """NAME.mcap -> NAME.recovered.mcap next to it."""
    return derived_output(source, RECOVERED_TAG)


def _check_paths(source: Path, output: Path, *, overwrite: bool) -> None:
    if not source.is_file():
        raise CorruptRecordingError(f"{source}: no such file")
    if is_input(source, output):
        raise InvalidDataError(f"{output}: is the input; recover never writes over its input")
    check_new_output(output, overwrite=overwrite)


def _walked(mf: McapFile, report: RecoverReport) -> None:
    """What the walk met; schemas and channels defined only inside chunks learnt before the copy."""
    report.complete = mf.data_ended and mf.stopped_at is None and mf.buf[mf.size - len(MAGIC):] == MAGIC
    report.resyncs, report.bytes_skipped = mf.resyncs, mf.bytes_skipped
    report.problems.extend(p for p in mf.problems if "no footer" not in p or not report.complete)
    mf.load_chunk_definitions()  # a damaged chunk is counted by the copy


def _counted(rewriter: Rewriter, stats: RewriteStats, mf: McapFile, report: RecoverReport) -> None:
    report.chunks_kept, report.chunks_damaged = stats.chunks_rebuilt + stats.chunks_copied, stats.chunks_damaged
    report.problems.extend(stats.problems)
    for cid, n in sorted(rewriter.kept_counts().items()):
        topic = mf.channels[cid].topic
        report.messages[topic] = report.messages.get(topic, 0) + n
    report.orphan_messages = stats.orphan_messages
    if report.orphan_messages:
        report.problems.append(f"{report.orphan_messages} messages on channels whose definition was lost")
    report.metadata, report.attachments = stats.metadata_copied, stats.attachments_copied
