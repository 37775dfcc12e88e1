"""The Python API restates no default (issue 22, "each default once"): an option of a config
dataclass reaches the library through the function's **options, and a keyword both the API
function and the library function take has the same default in both."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from etouch_tools import api


def _pairs() -> list[tuple[str, object, tuple[type, ...]]]:
    from etouch_tools.app.live import LiveConfig, record_live
    from etouch_tools.classify.core import ClassifyOptions, classify_file
    from etouch_tools.fleet.run import FleetConfig, classify_many
    from etouch_tools.ingest.cutting import CutConfig, cut_dataset
    from etouch_tools.ingest.segments import label_file
    from etouch_tools.learn.evaluation import EvaluateConfig, evaluate
    from etouch_tools.learn.training import train
    from etouch_tools.study.harness import StudyConfig, run_study
    from etouch_tools.synth.dataset import DatasetConfig, SessionConfig, write_dataset, write_scripted_session
    from etouch_tools.tables.export import export_decisions

    return [  # API function, the library function it calls, the config dataclasses whose fields it forwards
        ("make_dataset", cut_dataset, (CutConfig,)), ("evaluate", evaluate, (EvaluateConfig,)),
        ("classify_many", classify_many, (FleetConfig, ClassifyOptions)), ("classify_file", classify_file, (ClassifyOptions,)),
        ("study", run_study, (StudyConfig,)), ("synth_dataset", write_dataset, (DatasetConfig,)),
        ("synth_session", write_scripted_session, (SessionConfig,)), ("record", record_live, (LiveConfig,)),
        ("label", label_file, ()), ("train", train, ()), ("export_decisions", export_decisions, ()),
    ]


def _defaults(fn: object) -> dict[str, object]:
    return {n: p.default for n, p in inspect.signature(fn).parameters.items()  # type: ignore[arg-type]
            if p.default is not p.empty}


@pytest.mark.parametrize("name, library, configs", _pairs(), ids=[p[0] for p in _pairs()])
def test_an_api_function_restates_no_library_default(name: str, library: object, configs: tuple[type, ...]) -> None:
    mine, theirs = _defaults(getattr(api, name)), _defaults(library)
    fields = {f.name for cls in configs for f in dataclasses.fields(cls) if "help" in f.metadata}
    assert sorted(set(mine) & fields) == [], f"api.{name} restates a config default: pass it on in **options"
    assert {n: v for n, v in mine.items() if n in theirs and theirs[n] != v} == {}, f"api.{name} drifted from {library}"


def test_the_forwarded_options_reach_the_library(tmp_path) -> None:
    """api.make_dataset's options are the library's: an unknown one is refused there, not swallowed."""
    with pytest.raises(TypeError, match="nope"):
        api.make_dataset([], tmp_path / "out", nope=1)
