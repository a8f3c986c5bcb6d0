"""How Rerun's catalog table shows a text cell, for every way of typing one: the episodes of a run in
a catalog dataset (as `intersect browse` serves them), each episode's outcome logged once per
candidate (a plain property, each text component as the column's type, other arrow string types, an
entity path, a link), one column each, rendered headless to a PNG; then each column's arrow type as
the segment table holds it and the component the table blueprint shows it as. With `--editable
PNG`, also a table entry (not a dataset) of the same outcomes, once plain and once as an editable
column, the one other way the table draws a text cell.

    .venv/bin/python scripts/string_cells.py runs/a OUT.png [--editable OUT2.png]
"""

from __future__ import annotations

import argparse
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

warnings.filterwarnings("ignore")

import pyarrow as pa  # noqa: E402
import rerun as rr  # noqa: E402
from rerun.blueprint.table import Column, TableBlueprint, TableLayout  # noqa: E402

from analysis.browse import episode_table  # noqa: E402
from recordings.rerun import catalog  # noqa: E402
from recordings.rerun.catalog import METRICS_LAYER, metric_column  # noqa: E402
from recordings.rerun.properties import APP_ID, recording_id  # noqa: E402
from recordings.rerun.viewer import rrd_for, screenshot_url  # noqa: E402

DATASET = "cells"
SETTLE_SECONDS = 15.0  # the viewer's start-up notifications cover the table's right side until then
SIZE = "1760x520"  # the header and the first rows


@dataclass(frozen=True)
class Candidate:
    """One way of typing a text cell: the arrow array logged for `word`, and the component the
    table blueprint shows the column as (None: the column's own)."""

    array: Any
    column_type: Any = None


def candidates(word: str) -> dict[str, Candidate]:
    """The outcome `word` as every candidate, by column header."""
    text = pa.array([word], pa.string())
    return {
        "plain": Candidate(text),
        "Text": Candidate(text, rr.components.Text),
        "Name": Candidate(text, rr.components.Name),
        "TextDoc": Candidate(text, rr.TextDocument.descriptor_text()),
        "LogLevel": Candidate(text, rr.components.TextLogLevel),
        "FrameId": Candidate(text, rr.components.TransformFrameId),
        "large": Candidate(pa.array([word], pa.large_string())),
        "view": Candidate(pa.array([word], pa.string_view())),
        "dict": Candidate(text.dictionary_encode()),
        "EntityPath": Candidate(text, "rerun.components.EntityPath"),
        "link": Candidate(pa.array([f"recording://{word}"], pa.string())),
    }


def shown_as(column_type: Any) -> str:
    """The component a column is shown as, by its type name (and field, for an archetype's)."""
    if column_type is None:
        return "its own type"
    if isinstance(column_type, rr.ComponentDescriptor):
        return f"{column_type.component_type} ({column_type.component})"
    return column_type if isinstance(column_type, str) else column_type.component_type()


def write_layer(rrd_id: str, word: str, folder: Path) -> Path:
    """A metrics layer holding the episode's outcome once per candidate."""
    return catalog.write_layer(rrd_id, {name: c.array for name, c in candidates(word).items()}, folder)


def blueprint(all_columns: list[str]) -> TableBlueprint:
    """The episode's link, then one column per candidate shown as its component; nothing else."""
    shown = [Column("recording link", name="episode"),
             *(Column(metric_column(name), name=name, column_type=c.column_type)
               for name, c in candidates("").items())]
    listed = {c.source for c in shown}
    return TableBlueprint(table_layout=TableLayout(
        columns=[*shown, *(Column(c, visible=False) for c in all_columns if c not in listed)]))


@contextmanager
def serve(run: Path) -> Iterator[tuple[str, dict[str, str]]]:
    """A catalog server holding the run's episodes with the candidate columns: the dataset's URL,
    and each candidate column's arrow type in the segment table."""
    rows = list(episode_table(run).iter_rows(named=True))
    with tempfile.TemporaryDirectory(prefix="string-cells-") as tmp, rr.server.Server(
            host="127.0.0.1", datasets={DATASET: [str(rrd_for(r["file"])) for r in rows]}) as server:
        client = server.client()
        dataset = client.get_dataset(DATASET)
        layers = [write_layer(recording_id(r["episode_id"], r["seed"]), r["outcome"], Path(tmp)).as_uri() for r in rows]
        dataset.register(layers, layer_name=METRICS_LAYER).wait()
        schema = dataset.segment_table().schema()
        path = Path(tmp) / "segments.rbl"
        blueprint(schema.names).save(APP_ID, path)
        dataset.register_blueprint(path.as_uri(), segment_table=True)
        types = {name: str(schema.field(metric_column(name)).type) for name in candidates("")}
        yield f"{server.url()}/dataset/{dataset.id}", types


def editable_table_png(run: Path) -> bytes:
    """The run's outcomes in a table entry, a plain column beside an editable one, rendered headless."""
    rows = list(episode_table(run).iter_rows(named=True))
    schema = pa.schema([pa.field("episode", pa.string(), metadata={"rerun:is_table_index": "true"}),
                        pa.field("outcome", pa.string()), pa.field("outcome (editable)", pa.string())])
    outcomes = pa.array([r["outcome"] for r in rows])
    with tempfile.TemporaryDirectory(prefix="string-cells-") as tmp, rr.server.Server(host="127.0.0.1") as server:
        table = server.client().create_table("outcomes", schema, Path(tmp).as_uri())
        table.append(pa.record_batch([pa.array([r["episode_id"] for r in rows]), outcomes, outcomes], schema=schema))
        layout = TableLayout(columns=[Column("episode"), Column("outcome"),
                                      Column("outcome (editable)", editable=True)])
        path = Path(tmp) / "table.rbl"
        TableBlueprint(table_layout=layout).save(APP_ID, path)
        table.register_blueprint(path.as_uri())
        png, _ = screenshot_url(f"{server.url()}/entry/{table.id}", size="1200x400", previews=False,
                                settle_seconds=SETTLE_SECONDS)
        return png


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("out", type=Path)
    parser.add_argument("--editable", type=Path, help="Also render a table entry with an editable text column here")
    args = parser.parse_args()
    with serve(args.run) as (url, types):
        png, _ = screenshot_url(url, size=SIZE, previews=False, settle_seconds=SETTLE_SECONDS)
    args.out.write_bytes(png)
    for name, candidate in candidates("").items():
        print(f"{name:10} {types[name]:22} shown as {shown_as(candidate.column_type)}")
    print(f"{args.out}: {len(png)} bytes")
    if args.editable:
        table_png = editable_table_png(args.run)
        args.editable.write_bytes(table_png)
        print(f"{args.editable}: {len(table_png)} bytes")


if __name__ == "__main__":
    main()
