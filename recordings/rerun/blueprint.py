"""The default layout saved in every .rrd: the junction from above, beside the time series and log."""

from __future__ import annotations

import functools

import rerun.blueprint as rrb

# Entity paths shared by the writer and the blueprint.
WORLD = "/world"  # the top-down map: y up through a static Transform3D scale [1, -1, 1]
PLOTS = "/plots"
LOG = "/log"
DECISION = "/decision"  # the decision in force, as a text document


# What the junction view shows first, in metres around the junction centre (view coordinates are
# the map's with y flipped, so the y range is the map's y range negated).
VIEW_X = (-32.0, 32.0)
VIEW_Y = (-9.0, 26.0)


@functools.cache
def default_blueprint() -> rrb.Blueprint:
    junction = rrb.Spatial2DView(
        name="Junction (top-down, y north)", origin="/", contents=[f"{WORLD}/**"],
        visual_bounds=rrb.VisualBounds2D(x_range=list(VIEW_X), y_range=list(VIEW_Y)))
    legend = rrb.PlotLegend(corner="LeftTop")
    plots = rrb.Vertical(
        rrb.TextDocumentView(name="Decision in force", origin=DECISION),
        rrb.TimeSeriesView(name="Ego speed and acceleration", origin=f"{PLOTS}/ego", plot_legend=legend),
        rrb.TimeSeriesView(name="Action and root Q", origin=f"{PLOTS}/decision", plot_legend=legend),
        rrb.TimeSeriesView(name="Tracks: mu_CA", origin=f"{PLOTS}/mu_ca", plot_legend=legend),
        rrb.TimeSeriesView(name="Prediction error per horizon (m)", origin=f"{PLOTS}/prediction_error",
                           plot_legend=legend),
        row_shares=[1.9, 1, 1, 1, 1],
    )
    log = rrb.TextLogView(name="Events and decisions", origin=LOG)
    layout = rrb.Horizontal(rrb.Vertical(junction, log, row_shares=[4, 1]), plots, column_shares=[3, 2])
    return rrb.Blueprint(layout, rrb.TimePanel(state="collapsed"), rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), collapse_panels=False)
