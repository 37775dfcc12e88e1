"""`etouch-tools demo`: synth -> classify -> .rrd in one command, with real files."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from etouch_tools import wellknown as wk
from etouch_tools.cli import app
from etouch_tools.session.reader import SessionReader
from etouch_tools.snn import default_model_dir
from etouch_tools.view import entities as ent
from view_sessions import rrd_column


@pytest.fixture(scope="module")
def model_args(tmp_path_factory):
    """The shipped model when it is in the package; else a random (untrained) one of the same shape."""
    if (default_model_dir() / "model.json").exists():
        return []
    from conftest import write_random_model

    path = write_random_model(tmp_path_factory.mktemp("model") / "m")
    return ["--model", str(path)]


def test_demo_makes_a_classified_session_and_its_view(tmp_path, model_args):
    out = tmp_path / "demo"
    result = CliRunner().invoke(app, ["demo", "--out", str(out), "--no-open", *model_args])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in out.iterdir()) == ["demo.etouch.mcap", "demo.mcap", "demo.rrd"]
    assert f"rerun {out / 'demo.rrd'}" in result.stdout
    with SessionReader(out / "demo.etouch.mcap") as r:
        counts = {t: c for t, (_, c) in r.channels().items()}
        seed = r.metadata_json(wk.METADATA_SESSION)["seed"]
    assert all(counts.get(t, 0) > 0 for t in wk.ANNOTATED_TOPICS)
    assert counts[wk.TOPIC_FRAME] == 8000 and counts[wk.TOPIC_LABEL_TRUTH] == 4 and int(seed) == 7
    t, _, states = rrd_column(out / "demo.rrd", ent.ESTIMATE, "StateChange:state")
    assert len(t) == counts[wk.TOPIC_CLASS]
    assert {s[0] for s in states.to_pylist()} <= set(wk.EMOTIONS)
    lanes = rrd_column(out / "demo.rrd", ent.TRUTH, "StateChange:state")[2].to_pylist()
    assert [s[0] for s in lanes] == ["neutral", "comfort", "affection", "stress", ent.UNLABELLED]


def test_demo_rejects_a_bad_script_in_one_line(tmp_path):
    result = CliRunner().invoke(app, ["demo", "--out", str(tmp_path), "--no-open", "--script", "joy:5"])
    assert result.exit_code == 1
    assert len(result.stderr.strip().splitlines()) == 1 and not (tmp_path / "demo.mcap").exists()


def test_cli_defaults_match_the_library():
    import inspect

    import typer.main

    from etouch_tools.app.demo import DemoConfig, run_demo

    shown = {p.name: p.default for p in typer.main.get_command(app).commands["demo"].params}
    taken = {n: p.default for n, p in inspect.signature(run_demo).parameters.items()}
    assert (shown["script"], shown["seed"]) == (taken["script"], taken["seed"]) == (DemoConfig.script, DemoConfig.seed)
