"""Structured notes: a note is its text and a kind; the CLI picks what to print by kind."""

from __future__ import annotations

import json
import pickle

import pytest

from etouch_tools.notes import FILE, INFO, RESULT, Note, kind_of
from etouch_tools.session.model import SkinLayout
from etouch_tools.snn import load_model


def test_a_note_is_its_text_and_keeps_its_kind_across_processes() -> None:
    note = Note("modalities: no temperature channels", kind=RESULT)
    assert note == "modalities: no temperature channels" and json.dumps([note]) == '["modalities: no temperature channels"]'
    back = pickle.loads(pickle.dumps(note))
    assert back == note and kind_of(back) == RESULT
    assert kind_of("a plain string") == INFO


def test_an_unknown_kind_is_refused() -> None:
    with pytest.raises(ValueError, match="kind"):
        Note("x", kind="loud")


def test_what_changes_a_result_is_marked_so_by_whoever_writes_it() -> None:
    from dataclasses import replace

    from etouch_tools.classify.behaviour_map import resolve
    from etouch_tools.classify.report import left_out_note

    raw = replace(SkinLayout.canonical(), pressure_unit="raw", pressure_full_scale=0.0, temperature_names=())
    notes = load_model(None).preprocessor(raw).notes
    assert {kind_of(n) for n in notes if n.startswith(("modalities:", "pressure in"))} == {RESULT}
    _, behaviour = resolve(("stress", "neutral", "purr"), None)
    assert behaviour and all(kind_of(n) == RESULT for n in behaviour)
    assert kind_of(left_out_note({"wave": 2.0}, 0.1)) == FILE
