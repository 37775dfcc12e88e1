"""The view's panels are named for any class set, and the heat map for the layout's pressure unit."""

from __future__ import annotations

from dataclasses import replace

import pytest

from etouch_tools.session.model import SkinLayout
from etouch_tools.view.blueprint import build_blueprint
from etouch_tools.view.plan import views_for


def _names(item, out: list[str]) -> list[str]:
    if getattr(item, "name", None):
        out.append(item.name)
    for child in getattr(item, "contents", None) or []:
        _names(child, out)
    return out


@pytest.mark.parametrize(("unit", "title"), [("kPa", "Pressure (kPa)"), ("raw", "Pressure (raw)")])
def test_panels_name_classes_responses_and_the_pressure_unit(unit: str, title: str) -> None:
    layout = replace(SkinLayout.canonical(), pressure_unit=unit)
    names = _names(build_blueprint(views_for(layout=layout, has=lambda _topic: True)).root_container, [])
    assert title in names and "Class: truth, estimate, response" in names and "Class probabilities" in names
    assert not [n for n in names if "emotion" in n.lower() or "gesture" in n.lower() or (unit == "raw" and "kPa" in n)]
