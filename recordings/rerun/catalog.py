"""Many episodes in one Rerun viewer, through Rerun's own catalog server (rerun-sdk[catalog]).

Each run directory becomes one dataset (its episodes' .rrd files, one segment each). Beside each
episode's recording, a "metrics" layer (a tiny .rrd of the same recording id that holds only a
`metrics` property group) adds the episode's metrics to the dataset's segment table, so the viewer
lists every episode with its outcome, times and failure class, each row a link to the episode (which
opens with its default blueprint). A table blueprint registered on the dataset orders those
columns first, hides the config columns, adds a small preview of the junction and sorts the rows.
The server binds 127.0.0.1 only.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rerun as rr

from recordings.rerun import private_api
from recordings.rerun.blueprint import WORLD
from recordings.rerun.properties import APP_ID

METRICS_LAYER = "metrics"
RANK = "rank"  # the row order asked for (--sort), kept as a property the table sorts by
PREVIEW_X = (-20.0, 20.0)  # m around the junction centre (view y is the map's negated)
PREVIEW_Y = (-10.0, 22.0)


@dataclass(frozen=True)
class CatalogEpisode:
    """One episode for the catalog: its .rrd, its recording id and its metrics (name -> value)."""

    rrd: Path
    recording_id: str
    metrics: dict[str, Any]


@dataclass(frozen=True)
class Catalog:
    """A running catalog server and the viewer URL of each dataset (one per run)."""

    url: str
    datasets: dict[str, str]  # dataset name -> its URL (the segment table in the viewer)


NO_VALUE = "-"  # a text metric without a value (a success's failure class)


def property_value(value: Any) -> Any:
    """A metric as a recording property: None becomes NaN."""
    if value is None:
        return math.nan
    return value


def has_value(value: Any) -> bool:
    return value is not None and value != NO_VALUE and not (isinstance(value, float) and math.isnan(value))


def valued_metrics(episodes: Sequence[CatalogEpisode]) -> set[str]:
    """The metrics some of the episodes have a value for."""
    return {name for e in episodes for name, value in e.metrics.items() if has_value(value)}


def layer_values(metrics: dict[str, Any], valued: set[str]) -> dict[str, Any]:
    """The properties of an episode's metrics layer: its metrics with a value. The table draws the
    cell of a metric left out as a plain "-" (every value, text and "-" ones too, it draws quoted). A
    metric without a value in any episode of the dataset (not in `valued`) keeps its placeholder
    (NO_VALUE, or NaN), since the segment table holds a column only if some segment has it."""
    return {k: property_value(v) for k, v in metrics.items() if has_value(v) or k not in valued}


def write_metrics_layer(episode: CatalogEpisode, folder: Path, valued: set[str]) -> Path:
    """A .rrd holding only the episode's `metrics` property group (`layer_values`), under its
    recording id."""
    return write_layer(episode.recording_id, layer_values(episode.metrics, valued), folder)


def write_layer(recording_id: str, values: dict[str, Any], folder: Path) -> Path:
    """`folder/<recording_id>.metrics.rrd`: a recording holding only the `metrics` property group,
    which the catalog's table layers onto the episode's own recording of that id."""
    path = folder / f"{recording_id}.metrics.rrd"
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id, send_properties=False)
    try:
        rec.save(path)
        rec.send_property(METRICS_LAYER, rr.AnyValues(**values))
        rec.flush()
        rec.disconnect()
    finally:
        del rec
        private_api.cleanup_recordings()
    return path


def metric_column(name: str) -> str:
    return f"property:{METRICS_LAYER}:{name}"


def preview_view() -> Any:
    """The junction as a thumbnail: framed on the conflict zone, without the labels that at this
    size only cover the cars (every archetype of the map shows no label by default in this view)."""
    import rerun.blueprint as rrb

    unlabelled = [kind.from_fields(show_labels=False) for kind in (rr.LineStrips2D, rr.Points2D, rr.Arrows2D)]
    return rrb.Spatial2DView(name="junction", origin="/", contents=[f"{WORLD}/**"], defaults=unlabelled,
                             visual_bounds=rrb.VisualBounds2D(x_range=list(PREVIEW_X), y_range=list(PREVIEW_Y)))


def segment_table_blueprint(columns: Sequence[str], all_columns: Sequence[str], preview: bool,
                            labels: dict[str, str] | None = None) -> Any:
    """The episode's link (with a preview of the junction above it when `preview`: the row then
    grows to the preview's height, one line without), the metrics `columns` in order; every other
    column hidden; rows in RANK order."""
    from rerun.blueprint.table import Column, PreviewCell, SortBy, TableBlueprint, TableLayout

    link = Column("recording link", name="episode", column_type=PreviewCell(preview_view()) if preview else None)
    names = {c: (labels or {}).get(c, c.replace("_", " ")) for c in columns if c != RANK}
    shown = [link, *(Column(metric_column(c), name=name) for c, name in names.items())]
    listed = {"recording link", *(metric_column(c) for c in columns if c != RANK)}
    hidden = [Column(c, visible=False) for c in all_columns if c not in listed]
    return TableBlueprint(table_layout=TableLayout(columns=[*shown, *hidden]),
                          sort_by=SortBy(metric_column(RANK), direction="ascending"))


@contextmanager
def serve(runs: dict[str, list[CatalogEpisode]], preview: bool = True,
          labels: dict[str, str] | None = None) -> Iterator[Catalog]:
    """A catalog server on 127.0.0.1 holding one dataset per run, with its metrics layer and table
    blueprint, for as long as the context lasts."""
    with tempfile.TemporaryDirectory(prefix="intersect-browse-") as tmp, rr.server.Server(
            host="127.0.0.1", datasets={name: [str(e.rrd) for e in eps] for name, eps in runs.items()}) as server:
        client = server.client()
        urls = {}
        for name, episodes in runs.items():
            folder = Path(tmp) / name
            folder.mkdir()
            dataset = client.get_dataset(name)
            valued = valued_metrics(episodes)
            layers = [write_metrics_layer(e, folder, valued).as_uri() for e in episodes]
            dataset.register(layers, layer_name=METRICS_LAYER).wait()
            columns = dataset.segment_table().schema().names
            blueprint = folder / "segments.rbl"
            segment_table_blueprint(list(episodes[0].metrics), columns, preview, labels).save(APP_ID, blueprint)
            dataset.register_blueprint(blueprint.as_uri(), segment_table=True)
            urls[name] = f"{server.url()}/dataset/{dataset.id}"
        yield Catalog(server.url(), urls)


def wait_forever() -> None:
    """Keep the server up until Ctrl-C."""
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        return
