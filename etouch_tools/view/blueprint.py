"""The default layout of a session in the Rerun viewer (embedded in every recording)."""

from __future__ import annotations

from typing import Any

from etouch_tools.view import entities as ent


def build_blueprint(views: dict[str, Any]) -> Any:
    """Rows: skin | SNN rasters | class | behaviour, log and session info; only views with data.

    `views` maps frames, temperature, electrostatic, input_spikes, hidden_spikes, class, truth,
    behaviour (default False) and info (default True) to whether the file has them, and
    pressure_unit to the layout's pressure unit (default kPa; "raw" for uncalibrated counts).
    """
    import rerun.blueprint as rrb

    no_legend = rrb.PlotLegend(visible=False)
    rows: list[Any] = []

    skin = []
    if views.get("frames"):
        skin.append(rrb.Spatial2DView(origin=ent.PRESSURE, name=f"Pressure ({views.get('pressure_unit') or 'kPa'})"))
        if views.get("temperature"):
            skin.append(rrb.TimeSeriesView(origin=ent.TEMPERATURE, name="Temperature (°C)", plot_legend=no_legend))
        if views.get("electrostatic"):
            skin.append(rrb.TimeSeriesView(origin=ent.ELECTROSTATIC, name="Electrostatic (0-1)", plot_legend=no_legend))
    if skin:
        rows.append(rrb.Horizontal(*skin, column_shares=[1.0] + [1.5] * (len(skin) - 1)))

    rasters = [
        rrb.TimeSeriesView(origin=entity, name=name, plot_legend=no_legend)
        for key, entity, name in (
            ("input_spikes", ent.INPUT_SPIKES, "Input spikes (neuron)"),
            ("hidden_spikes", ent.HIDDEN_SPIKES, "Hidden spikes (neuron)"),
        )
        if views.get(key)
    ]
    if rasters:
        rows.append(rrb.Horizontal(*rasters))

    lanes = [e for key, e in (("truth", ent.TRUTH), ("class", ent.ESTIMATE), ("behaviour", ent.RESPONSE)) if views.get(key)]
    classes: list[Any] = []
    if lanes:
        classes.append(rrb.StateTimelineView(origin="/", contents=lanes, name="Class: truth, estimate, response"))
    if views.get("class"):
        classes.append(
            rrb.TimeSeriesView(
                origin=ent.PROBABILITIES,
                name="Class probabilities",
                axis_y=rrb.ScalarAxis(range=(0.0, 1.0), zoom_lock=True),
            )
        )
    if classes:
        rows.append(rrb.Horizontal(*classes))

    bottom: list[Any] = []
    if views.get("behaviour"):
        bottom.append(
            rrb.Vertical(
                rrb.TimeSeriesView(origin=ent.GRIP_FORCE, name="Grip force (N)", plot_legend=no_legend),
                rrb.TimeSeriesView(origin=ent.RESPONSE_DELAY, name="Response delay (s)", plot_legend=no_legend),
                rrb.TimeSeriesView(origin=ent.INTENSITY, name="Interaction intensity", plot_legend=no_legend),
                name="Behaviour commands",
            )
        )
        bottom.append(rrb.TextLogView(origin=ent.EVENTS, name="Behaviour decisions", columns=_log_columns()))
    if views.get("info", True):  # the live recorder logs no session panel
        bottom.append(rrb.TextDocumentView(origin=ent.INFO, name="Session"))
    if bottom:
        rows.append(rrb.Horizontal(*bottom, column_shares=[1.0, 1.6, 1.0][: len(bottom)]))

    shares = [1.0] * (len(rows) - 1) + [1.4 if bottom else 1.0]
    return rrb.Blueprint(
        rrb.Vertical(*rows, row_shares=shares),
        rrb.TimePanel(timeline=ent.TIMELINE_TIME, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        auto_views=False,
    )


def _log_columns() -> Any:
    """Level and the decision line (which starts with its time: the viewer's time column is too
    narrow to read); the entity path is the same on every line."""
    import rerun.blueprint as rrb
    from rerun.blueprint.encodings import TextLogColumn, TimelineColumn

    return rrb.archetypes.TextLogColumns(
        timeline_columns=[TimelineColumn(ent.TIMELINE_TIME, visible=False), TimelineColumn(ent.TIMELINE_FRAME, visible=False)],
        text_log_columns=[
            TextLogColumn("EntityPath", visible=False),
            TextLogColumn("LogLevel"),
            TextLogColumn("Body"),
        ],
    )
