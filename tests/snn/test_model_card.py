"""Hostile model cards and JSON inputs: each wrong field is one ModelError/one line naming it, a
model with non-finite parameters is refused at load, deep or huge JSON never reaches the parser's
recursion (one bounded loader: etouch_tools/jsonio.py)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from etouch_tools import jsonio
from etouch_tools.errors import InvalidDataError, ModelError
from etouch_tools.snn.model import default_model_dir, load_model


def _model_with(tmp_path: Path, change) -> Path:
    out = tmp_path / "model"
    shutil.copytree(default_model_dir(), out)
    card = json.loads((out / "model.json").read_text())
    change(card)
    (out / "model.json").write_text(json.dumps(card))  # NaN is written as the JSON literal NaN
    return out


def _set(path: str, value):
    def change(card: dict) -> None:
        node = card
        *parents, last = path.split(".")
        for p in parents:
            node = node[p]
        node[last] = value

    return change


CASES = [
    ("steps_per_window", 10**9),
    ("steps_per_window", 0),
    ("sub_steps", 0),
    ("sub_steps", 7),  # does not divide step_ns
    ("step_ns", -1),
    ("step_ns", "125000000"),
    ("encoder.delta_threshold", "abc"),
    ("encoder.seed", 1.5),
    ("modalities", ["temperature"]),
    ("modalities.temperature", "yes"),
    ("training", "a string"),
    ("training.config", 3),
    ("architecture.beta", math.nan),
    ("architecture.beta", 2.0),
    ("architecture.threshold", math.nan),
    ("architecture.threshold", 0.0),
    ("architecture.threshold", math.inf),
    ("normalisation.pressure_scale_kpa", math.nan),
    ("normalisation.pressure_scale_kpa", 0.0),
    ("normalisation.temperature_hi_c", -1.0),
    ("normalisation.electrostatic_lo", math.inf),
    ("class_names", [1, 2, 3, 4]),
    ("class_names", "stress"),
    ("model_id", 7),
    ("modality_dropout", math.nan),
]


@pytest.mark.parametrize(("field", "value"), CASES, ids=[f"{f}={v!r}"[:40] for f, v in CASES])
def test_a_bad_card_field_is_one_model_error_naming_it(tmp_path: Path, field: str, value) -> None:
    model = _model_with(tmp_path, _set(field, value))
    with pytest.raises(ModelError) as info:
        load_model(model)
    top = field.split(".")[0] if field != "sub_steps" else "sub_steps"
    assert top in str(info.value) and str(model) in str(info.value)


def test_a_missing_required_field_is_named(tmp_path: Path) -> None:
    model = _model_with(tmp_path, lambda card: card["architecture"].pop("beta"))
    with pytest.raises(ModelError, match="architecture.beta is missing"):
        load_model(model)


def test_the_shipped_card_passes() -> None:
    model = load_model()
    assert model.steps_per_window == 40 and math.isfinite(model.beta)


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "etouch_tools", *args], capture_output=True, text=True, timeout=120)


def _one_line(proc: subprocess.CompletedProcess, code: int, needle: str) -> None:
    assert proc.returncode == code, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], proc.stderr


@pytest.mark.parametrize(("field", "value"), [("architecture.beta", math.nan), ("steps_per_window", 10**9),
                                              ("sub_steps", 0), ("modalities", [1])])
@pytest.mark.slow
def test_classify_refuses_the_card_in_one_line(tmp_path: Path, session_file: Path, field: str, value) -> None:
    model = _model_with(tmp_path, _set(field, value))
    _one_line(_cli("classify", str(session_file), "--model", str(model), "-o", str(tmp_path / "out.mcap")), 1, field)
    assert not (tmp_path / "out.mcap").exists()


def _deep(depth: int) -> str:
    return "[" * depth + "]" * depth


@pytest.mark.parametrize("depth", [65, 5000, 100_000])
def test_deep_json_is_one_error(depth: int) -> None:
    with pytest.raises(InvalidDataError, match="nested deeper than 64"):
        jsonio.loads(_deep(depth), where="x.json")


def test_json_within_the_limits_parses_and_huge_json_is_refused(tmp_path: Path, monkeypatch) -> None:
    assert jsonio.loads(_deep(64), where="x") == json.loads(_deep(64))
    big = tmp_path / "big.json"
    big.write_text(json.dumps(["x" * 1000] * 2000))  # ~2 MB
    monkeypatch.setenv(jsonio.ENV_MAX_JSON_MIB, "1")
    with pytest.raises(InvalidDataError, match="larger than 1 MiB"):
        jsonio.load_file(big)
    monkeypatch.setenv(jsonio.ENV_MAX_JSON_MIB, "inf")
    with pytest.raises(InvalidDataError, match=jsonio.ENV_MAX_JSON_MIB):
        jsonio.load_file(big)


@pytest.mark.slow
def test_a_deep_model_card_is_one_line(tmp_path: Path, session_file: Path) -> None:
    model = tmp_path / "model"
    shutil.copytree(default_model_dir(), model)
    (model / "model.json").write_text('{"format": ' + _deep(100_000) + "}")
    _one_line(_cli("classify", str(session_file), "--model", str(model)), 1, "nested deeper")


@pytest.mark.slow
def test_a_deep_behaviour_map_is_one_line(tmp_path: Path, session_file: Path) -> None:
    bmap = tmp_path / "map.json"
    bmap.write_text('{"stress": ' + _deep(100_000) + "}")
    _one_line(_cli("classify", str(session_file), "--behaviour", str(bmap)), 1, "nested deeper")


@pytest.mark.slow
def test_a_deep_layout_is_one_line(tmp_path: Path) -> None:
    layout = tmp_path / "layout.json"
    layout.write_text('{"rows": ' + _deep(100_000) + "}")
    _one_line(_cli("record", "-o", str(tmp_path / "s.mcap"), "--layout", str(layout), "--duration", "0.1", "--fast"),
              1, "nested deeper")


def test_a_deep_label_map_is_one_error(tmp_path: Path) -> None:
    from etouch_tools.ingest.labels import LabelMap

    path = tmp_path / "labels.json"
    path.write_text('{"a": ' + _deep(100_000) + "}")
    with pytest.raises(InvalidDataError, match="nested deeper"):
        LabelMap.load(path)


def test_deep_capture_metadata_is_one_error(tmp_path: Path) -> None:
    from etouch_tools.ingest.captures import _meta

    with pytest.raises(InvalidDataError, match="nested deeper"):
        _meta(tmp_path / "c.npz", '{"a": ' + _deep(20_000) + "}")   # under the meta's size cap, over the depth limit
    with pytest.raises(InvalidDataError, match="characters of JSON"):
        _meta(tmp_path / "c.npz", '{"a": ' + _deep(100_000) + "}")
