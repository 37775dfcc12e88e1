"""Per-person normalisation (`learn.person_norm`, `TrainConfig.norm_per`, recipe `person-norm`,
`adapt --mode norm`): each person's touch normalised with a fit on that person's touch alone,
labels never read."""

from __future__ import annotations

import csv
import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from etouch_tools.cli import app
from etouch_tools.errors import InvalidDataError
from etouch_tools.learn import person_norm
from etouch_tools.learn.adapt import adapt
from etouch_tools.learn.dataset import load_dataset
from etouch_tools.learn.person_norm import group_fits, map_into, per_group, refit_like
from etouch_tools.learn.recipes import recipe_config
from etouch_tools.learn.training import TrainConfig, train
from etouch_tools.snn import load_model
from etouch_tools.snn.features import PRESSURE, Normalisation
from etouch_tools.snn.model import WEIGHTS_FILE, sha256_file

runner = CliRunner()
SUBJECT = "d12-s01"


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    from etouch_tools.synth.dataset import write_dataset

    out = tmp_path_factory.mktemp("pnorm") / "data"
    write_dataset(out, seed=12, per_class=6, subjects=3, duration_s=2.0)
    return out


@pytest.fixture(scope="module")
def ds(data: Path):
    cfg = TrainConfig()
    return load_dataset(data, step_ns=cfg.step_ns, sub_steps=cfg.sub_steps)


@pytest.fixture(scope="module")
def model(data: Path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pnorm-model") / "model"
    train(data, recipe_config("person-norm", epochs=1), out_dir=out)
    return out


def _scaled(raw: np.ndarray, gain: float) -> np.ndarray:
    out = raw.copy()
    out[:, PRESSURE] *= gain
    return out


@pytest.mark.parametrize("knee", [0.0, 4.0])
def test_mapped_into_the_models_units_a_session_reads_as_its_own_fit_would(knee: float) -> None:
    rng = np.random.default_rng(0)
    sessions = [rng.gamma(1.0, 3.0, (30, 192)) for _ in range(4)]
    target = Normalisation.fit(sessions, knee_kpa=knee)
    own = refit_like(target, [_scaled(s, 3.0) + 1.0 for s in sessions[:2]])
    raw = _scaled(sessions[3], 2.5)
    assert not np.allclose(target.apply(raw), own.apply(raw))  # the two fits differ: the test can fail
    assert np.allclose(target.apply(map_into(raw, own, target)), own.apply(raw), atol=1e-5)
    assert own.pressure_knee_kpa == knee and own.pressure_typical_peak_kpa == target.pressure_typical_peak_kpa


def test_a_fit_must_keep_the_models_knee() -> None:
    rng = np.random.default_rng(1)
    sessions = [rng.gamma(1.0, 3.0, (10, 192))]
    with pytest.raises(InvalidDataError, match="knee"):
        map_into(sessions[0], Normalisation.fit(sessions, knee_kpa=2.0), Normalisation.fit(sessions))


def test_the_per_person_fit_ignores_labels(ds) -> None:
    base = Normalisation.fit([it.raw for it in ds.items])
    fits = group_fits(ds, range(len(ds.items)), "subject", base)
    names = ds.class_names
    relabelled = dataclasses.replace(ds, items=[dataclasses.replace(it, label=names[(names.index(it.label) + 1) % len(names)])
                                                for it in ds.items])
    assert [it.label for it in relabelled.items] != [it.label for it in ds.items]
    assert group_fits(relabelled, range(len(ds.items)), "subject", base) == fits


def test_each_persons_sessions_get_that_persons_fit(ds) -> None:
    base = Normalisation.fit([it.raw for it in ds.items])
    people = sorted({it.subject for it in ds.items})
    # people pressing harder or softer: a gain per person the per-person fit takes out
    louder = dataclasses.replace(ds, items=[dataclasses.replace(it, raw=_scaled(it.raw, 1.0 + people.index(it.subject)))
                                            for it in ds.items])
    mapped, fits = per_group(louder, range(len(ds.items)), "subject", base)
    assert sorted(fits) == people and len({f.pressure_scale_kpa for f in fits.values()}) == len(people)
    for person in people:
        mine = [k for k, it in enumerate(louder.items) if it.subject == person]
        assert fits[person] == refit_like(base, [louder.items[k].raw for k in mine])
        for k in mine:
            assert np.allclose(base.apply(mapped.items[k].raw), fits[person].apply(louder.items[k].raw), atol=1e-5)
    assert louder.items[0].raw is not mapped.items[0].raw  # the data given is left as it was
    # the gain is gone: each person's touch reads as the unscaled touch under its own fit
    first = [k for k, it in enumerate(ds.items) if it.subject == people[2]][0]
    plain, _ = per_group(ds, range(len(ds.items)), "subject", base)
    assert np.allclose(base.apply(mapped.items[first].raw), base.apply(plain.items[first].raw), atol=1e-4)


def test_the_held_out_fit_reads_only_that_persons_sessions(ds) -> None:
    base = Normalisation.fit([it.raw for it in ds.items])
    held = [k for k, it in enumerate(ds.items) if it.subject == SUBJECT]
    mapped, fits = per_group(ds, held, "subject", base)
    assert list(fits) == [SUBJECT]
    others = dataclasses.replace(ds, items=[it if it.subject == SUBJECT else dataclasses.replace(it, raw=it.raw * 7.0)
                                            for it in ds.items])
    mapped_too, fits_too = per_group(others, held, "subject", base)
    assert fits_too == fits
    for k in held:
        assert np.array_equal(mapped.items[k].raw, mapped_too.items[k].raw)
    untouched = [k for k in range(len(ds.items)) if k not in held]
    assert all(mapped.items[k] is ds.items[k] for k in untouched)


def test_an_unknown_column_is_refused(ds) -> None:
    with pytest.raises(InvalidDataError, match="no such column"):
        group_fits(ds, range(len(ds.items)), "sensor", Normalisation.fit([it.raw for it in ds.items]))


def test_training_records_each_persons_fit_and_the_default_does_not(model: Path, ds) -> None:
    m = load_model(model)
    card = m.card["person_normalisation"]
    assert card["column"] == "subject" and m.card["training"]["config"]["norm_per"] == "subject"
    people = sorted({it.subject for it in ds.items})
    assert sorted(card["fits"]) == people  # the test part's person too, on their own touch
    at_step = load_dataset(ds.root, step_ns=m.step_ns, sub_steps=m.sub_steps)  # the window was fitted: another step
    mine = [it.raw for it in at_step.items if it.subject == SUBJECT]
    assert Normalisation.from_json(card["fits"][SUBJECT]) == refit_like(m.normalisation, mine)
    assert TrainConfig().norm_per == "" and recipe_config("default").norm_per == ""


def test_study_fits_the_held_out_person_inside_the_fold_on_their_own_touch(data: Path, ds, monkeypatch) -> None:
    from etouch_tools.study.folds import group_folds
    from etouch_tools.study.harness import run_study

    calls: list[tuple[set[str], list[int], str]] = []
    real = person_norm.per_group

    def spy(d, indices, column, target, **kw):
        idx = sorted(indices)
        calls.append(({d.items[i].subject for i in idx}, idx, str(d.root)))
        return real(d, idx, column, target, **kw)

    monkeypatch.setattr(person_norm, "per_group", spy)
    run_study(data, recipes=["person-norm"], refs=[], epochs=1)
    folds = group_folds(ds, "subject")
    scored = [c for c in calls if str(c[2]) == str(ds.root) and len(c[0]) == 1]
    # one held-out fit per fold, on exactly that fold's test sessions (the harness's data at the model's step)
    assert sorted(next(iter(c[0])) for c in scored) == sorted(f.held_out for f in folds)
    for subjects, idx, _ in scored:
        fold = next(f for f in folds if f.held_out in subjects)
        assert len(idx) == len(fold.test)


def test_adapt_norm_refits_without_labels_and_round_trips(model: Path, data: Path, tmp_path: Path) -> None:
    base = load_model(model)
    out = tmp_path / "refit"
    result = runner.invoke(app, ["adapt", str(model), str(data), "--mode", "norm", "--subject", SUBJECT, "-o", str(out)])
    assert result.exit_code == 0, result.output
    new = load_model(out)
    for name, w in base.arrays.items():
        assert np.array_equal(new.arrays[name], w)
    mine = [it.raw for it in load_dataset(data, step_ns=base.step_ns, sub_steps=base.sub_steps).items if it.subject == SUBJECT]
    assert new.normalisation == refit_like(base.normalisation, mine) != base.normalisation
    assert new.model_id != base.model_id and new.model_id.startswith(base.model_id.split("+")[0])
    a = new.card["adaptation"]
    assert (a["mode"], a["shots_per_class"], a["base_model"], a["subject"]) == ("norm", 0, base.model_id, SUBJECT)
    assert Normalisation.from_json(a["base_normalisation"]) == base.normalisation
    # labels are not read: scrambled labels give the same model
    rows = list(csv.DictReader((data / "manifest.csv").open()))
    scrambled = tmp_path / "scrambled"
    shutil.copytree(data, scrambled)
    with (scrambled / "manifest.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows({**r, "label": "no such class"} for r in rows)
    again, _ = adapt(model, scrambled, mode="norm", subject=SUBJECT, out_dir=tmp_path / "again")
    assert again.normalisation == new.normalisation and again.weights_sha256 == new.weights_sha256


def test_adapt_norm_refuses_shots_and_an_existing_model(model: Path, data: Path, tmp_path: Path) -> None:
    out = tmp_path / "m"
    shots = runner.invoke(app, ["adapt", str(model), str(data), "--mode", "norm", "--shots", "2", "-o", str(out)])
    assert shots.exit_code == 1 and "reads no labels" in shots.output and not out.exists()
    none = runner.invoke(app, ["adapt", str(model), str(data), "-o", str(out)])  # readout needs shots
    assert none.exit_code == 1 and "--mode norm" in none.output and "Traceback" not in none.output
    assert runner.invoke(app, ["adapt", str(model), str(data), "--mode", "norm", "-o", str(out)]).exit_code == 0
    before = sha256_file(out / "model.json")
    again = runner.invoke(app, ["adapt", str(model), str(data), "--mode", "norm", "--subject", SUBJECT, "-o", str(out)])
    assert again.exit_code == 1 and "--overwrite" in again.output and sha256_file(out / "model.json") == before
    forced = runner.invoke(app, ["adapt", str(model), str(data), "--mode", "norm", "--subject", SUBJECT, "-o", str(out),
                                 "--overwrite"])
    assert forced.exit_code == 0, forced.output
    assert sha256_file(out / "model.json") != before and (out / WEIGHTS_FILE).is_file()


def test_the_typical_rule_scales_by_a_persons_median_peak_where_the_quantile_saturates() -> None:
    def sessions(peaks: list[float]) -> list[np.ndarray]:
        out = []
        for peak in peaks:
            raw = np.zeros((40, 192))
            raw[10:20, PRESSURE.start:PRESSURE.start + 6] = min(peak, 20.0)  # a pad saturating at 20
            out.append(raw)
        return out

    base = Normalisation.fit(sessions([4, 5, 6, 7, 8, 9]))
    soft = sessions([2, 2.5, 3, 3.5, 4, 4.5])
    by_quantile, by_peak = refit_like(base, soft), refit_like(base, soft, typical=True)
    assert by_quantile.pressure_scale_kpa == pytest.approx(base.pressure_scale_kpa * 0.5, rel=0.05)
    assert by_peak.pressure_scale_kpa == pytest.approx(base.pressure_scale_kpa * 0.5, rel=1e-6)
    one_hard = sessions([2, 2.5, 3, 3.5, 4, 40])  # one press at full scale: the quantile follows it, a typical touch does not
    assert refit_like(base, one_hard).pressure_scale_kpa > 2 * base.pressure_scale_kpa
    assert refit_like(base, one_hard, typical=True).pressure_scale_kpa == pytest.approx(base.pressure_scale_kpa * 0.5, rel=1e-6)


@pytest.mark.slow
@pytest.mark.shared_data("real-dev/shearsense-mar")
def test_person_norm_on_shearsense_as_the_docs_show(tmp_path: Path) -> None:
    """docs/study.md's commands with one epoch, one recipe and the cheap reference: each held-out
    person is scored after their own fit, and the study says so."""
    import json

    from conftest import shared_data_path

    imported = tmp_path / "ss-mar"
    result = runner.invoke(app, ["import", str(shared_data_path("real-dev", "shearsense-mar")), "-o", str(imported),
                                 "--pressure-full-scale", "256"])
    assert result.exit_code == 0, result.output
    out = tmp_path / "study.json"
    result = runner.invoke(app, ["study", str(imported), "--cv", "subject", "--recipe", "person-norm", "--refs", "summary",
                                 "--epochs", "1", "--seeds", "0", "--json", str(out)])
    assert result.exit_code == 0, result.output
    r = json.loads(out.read_text())
    assert len(r["folds"]) == 12 and "SNN person-norm" in result.output
    assert "transductive" in next(m["description"] for m in r["methods"] if m["name"] == "SNN person-norm")
