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
# the map's with y flipped, so the y range is the map's y range negated): the conflict zone, the
# stop line with the ego behind it and both turns' goal lines, filling the view's width.
VIEW_X = (-21.0, 21.0)
VIEW_Y = (-6.0, 13.0)
# On an occluded junction the view also shows the lanes behind the corner buildings, where the
# hidden cars and the phantoms are: the main road out to 50 m on either side.
OCCLUDED_VIEW_X = (-50.0, 50.0)
OCCLUDED_VIEW_Y = (-20.0, 24.0)
JUNCTION_VIEW = "Junction (top-down, y north; boxes: cars, ellipses: belief 2σ, lines: predictions)"


@functools.cache
def default_blueprint(has_q: bool = True, occluded: bool = False) -> rrb.Blueprint:
    """The layout; `has_q`: the policy's decisions carry root Q values (POMCP, POMCPOW), plotted apart
    from the action; without them that view shows the TTC rule's time to collision per car.
    `occluded`: the episode has obstacles, and the junction view is framed wider."""
    x_range, y_range = (OCCLUDED_VIEW_X, OCCLUDED_VIEW_Y) if occluded else (VIEW_X, VIEW_Y)
    junction = rrb.Spatial2DView(
        name=JUNCTION_VIEW, origin="/", contents=[f"{WORLD}/**"],
        visual_bounds=rrb.VisualBounds2D(x_range=list(x_range), y_range=list(y_range)))
    # Each legend in the corner its lines leave empty: speed rises from the bottom left; early on only
    # the short horizons' small errors fall due; root Q starts high and falls late; mu_CA (0..1) gets
    # an axis to 1.6, the legend above its lines.
    top_left, bottom_left = rrb.PlotLegend(corner="LeftTop"), rrb.PlotLegend(corner="LeftBottom")
    if has_q:
        values = rrb.TimeSeriesView(name="Root Q per action", origin=f"{PLOTS}/decision/q", plot_legend=bottom_left)
    else:
        values = rrb.TimeSeriesView(name="Time to collision per car (s)", origin=PLOTS,
                                    contents=[f"{PLOTS}/ttc/**", f"{PLOTS}/decision/min_ttc"],
                                    plot_legend=rrb.PlotLegend(corner="RightTop"))
    plots = rrb.Vertical(
        rrb.TextDocumentView(name="Decision in force", origin=DECISION),
        rrb.TimeSeriesView(name="Ego speed and acceleration", origin=f"{PLOTS}/ego", plot_legend=top_left),
        rrb.TimeSeriesView(name="Action (m/s²)", origin=f"{PLOTS}/decision",  # with the two-ego view's second
                           contents=[f"{PLOTS}/decision/action", f"{PLOTS}/decision/ghost_action"],
                           plot_legend=rrb.PlotLegend(corner="RightBottom")),
        values,
        rrb.TimeSeriesView(name="Tracks: mu_CA", origin=f"{PLOTS}/mu_ca", plot_legend=rrb.PlotLegend(corner="RightTop"),
                           axis_y=rrb.ScalarAxis(range=(0.0, 1.6))),
        rrb.TimeSeriesView(name="Prediction error per horizon (m)", origin=f"{PLOTS}/prediction_error",
                           plot_legend=top_left),
        row_shares=[1.9, 1, 0.7, 1, 1, 1],
    )
    log = rrb.TextLogView(name="Events and decisions", origin=LOG)
    layout = rrb.Horizontal(rrb.Vertical(junction, log, row_shares=[4, 1]), plots, column_shares=[3, 2])
    return rrb.Blueprint(layout, rrb.TimePanel(state="collapsed"), rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), collapse_panels=False)
