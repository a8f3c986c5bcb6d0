"""The default layout saved in every .rrd: the junction from above, beside the time series and log."""

from __future__ import annotations

import functools

import rerun.blueprint as rrb

# Entity paths shared by the writer and the blueprint.
WORLD = "/world"  # the top-down map: y up through a static Transform3D scale [1, -1, 1]
PLOTS = "/plots"
LOG = "/log"

# What the junction view shows first, in metres around the junction centre (view coordinates are
# the map's with y flipped, so the y range is the map's y range negated).
VIEW_X = (-45.0, 45.0)
VIEW_Y = (-20.0, 35.0)


@functools.cache
def default_blueprint() -> rrb.Blueprint:
    junction = rrb.Spatial2DView(
        name="Junction (top-down, y north)", origin="/", contents=[f"{WORLD}/**"],
        visual_bounds=rrb.VisualBounds2D(x_range=list(VIEW_X), y_range=list(VIEW_Y)))
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="Ego speed and acceleration", origin=f"{PLOTS}/ego"),
        rrb.TimeSeriesView(name="Action and root Q", origin=f"{PLOTS}/decision"),
        rrb.TimeSeriesView(name="Tracks: mu_CA", origin=f"{PLOTS}/mu_ca"),
        rrb.TimeSeriesView(name="Prediction error per horizon (m)", origin=f"{PLOTS}/prediction_error"),
    )
    log = rrb.TextLogView(name="Events and decisions", origin=LOG)
    layout = rrb.Horizontal(rrb.Vertical(junction, log, row_shares=[3, 1]), plots, column_shares=[3, 2])
    return rrb.Blueprint(layout, rrb.TimePanel(state="collapsed"), rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), collapse_panels=False)
