"""Notes on a result, structured: each is its text (it prints, compares and serialises as a string)
and a kind that says who must see it, so the CLI decides by kind, not by matching the text.

    from etouch_tools.notes import Note, RESULT
    notes.append(Note("modalities: no temperature channels in this file ...", kind=RESULT))
"""

from __future__ import annotations

RESULT = "result"  # the result rests on an adaptation or a guess (modalities, pressure scaling, an unmapped class): say it once per batch
FILE = "file"      # something happened to one file (retried, decisions not written, truth measured without some labels): say it per file
INFO = "info"      # how the work was done; in the report only
KINDS = (RESULT, FILE, INFO)


class Note(str):
    """A note's text with its kind (`RESULT`, `FILE` or `INFO`)."""

    kind: str

    def __new__(cls, text: str, *, kind: str = INFO) -> Note:
        if kind not in KINDS:
            raise ValueError(f"note kind {kind!r} is none of {KINDS}")
        note = super().__new__(cls, text)
        note.kind = kind
        return note

    def __reduce__(self) -> tuple[object, ...]:  # worker processes and Ray send notes back pickled
        return (_note, (str(self), self.kind))


def _note(text: str, kind: str) -> Note:
    return Note(text, kind=kind)


def kind_of(note: str) -> str:
    """A plain string is an `INFO` note."""
    return getattr(note, "kind", INFO)
