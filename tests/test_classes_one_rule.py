"""The class-set rule ("the four emotions when every label is one") is `classes.class_set`, once:
the import's label map, a labelled session's map and a dataset's class set all follow it."""

from __future__ import annotations

import ast
from pathlib import Path

from etouch_tools import wellknown as wk
from etouch_tools.classes import class_set, label_map_of
from etouch_tools.ingest.labels import LabelMap
from etouch_tools.ingest.segments import label_map_for

PACKAGE = Path(__file__).resolve().parents[1] / "etouch_tools"


def test_the_rule() -> None:
    assert class_set(["comfort", "stress"]) == wk.EMOTIONS  # a dataset without one emotion keeps all four
    assert class_set([]) == wk.EMOTIONS
    assert class_set(["tap", "pat", "tap"]) == ("tap", "pat")  # the caller's order, a repeat once
    assert class_set(["stress", "tap"]) == ("stress", "tap")


def test_every_caller_follows_it() -> None:
    assert label_map_for(["comfort", "stress"]) == wk.LABEL_MAP
    assert label_map_for(["tap", "pat"]) == label_map_of(("pat", "tap"))  # sorted: a segment CSV has no order
    assert LabelMap({"a": "stress", "b": "comfort"}, "m.json").class_names == wk.EMOTIONS
    assert LabelMap({"a": "tap", "b": None, "c": "pat"}, "m.json").class_names == ("tap", "pat")  # the map's order


def test_no_module_but_classes_tests_labels_against_the_emotions() -> None:
    """`<= set(wk.EMOTIONS)` (a label set inside the four emotions) is spelt in classes.py alone."""
    spelt = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name == "classes.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.Compare) and any(isinstance(op, ast.LtE) for op in node.ops)
                    and "EMOTIONS" in ast.unparse(node)):
                spelt.append(f"{path.relative_to(PACKAGE)}:{node.lineno}")
    assert spelt == []
