"""`intersect browse` (Rerun's catalog server on 127.0.0.1, a metrics table beside the episodes) and
two egos in one view, on real runs in the real viewer (headless, software Vulkan)."""

from __future__ import annotations

import inspect
import io
from pathlib import Path
from types import SimpleNamespace
from urllib.parse import urlparse

import numpy as np
import polars as pl
import pytest
import rerun as rr
from rerun.blueprint.table import PreviewCell
from typer.testing import CliRunner

from analysis.browse import BrowseError, dataset_names, episode_table, select
from cli.compare_cmds import browse
from cli.main import app
from recordings.format.mcap_reader import read_episode
from recordings.rerun.catalog import CatalogEpisode, metric_column, preview_view, segment_table_blueprint, serve
from recordings.rerun.entities import decision_markdown
from recordings.rerun.properties import recording_id
from recordings.rerun.rrd_reader import read_rrd
from recordings.rerun.viewer import rrd_for, table_ready, vulkan_missing

needs_viewer = pytest.mark.skipif(vulkan_missing() is not None, reason=f"headless viewer: {vulkan_missing()}")


@pytest.fixture(autouse=True)
def own_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("INTERSECT_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


def test_where_and_sort_select_and_order_the_episodes(ttc_run: Path) -> None:
    table = episode_table(ttc_run)
    assert table.height == 3 and {"outcome", "failure_class", "min_ttc", "file"} <= set(table.columns)
    ordered = select(table, "outcome = 'success'", "-time_to_cross")
    assert ordered["time_to_cross"].to_list() == sorted(table["time_to_cross"].to_list(), reverse=True)
    assert select(table, "time_to_cross > 1000", None).is_empty()
    with pytest.raises(BrowseError, match="--where"):
        select(table, "no_such_column > 1", None)
    with pytest.raises(BrowseError, match="--sort speed: no such column"):
        select(table, None, "speed")


def test_catalog_serves_the_episodes_with_their_metrics_on_localhost(ttc_run: Path, random_run: Path) -> None:
    runs = {}
    for name, run in (("ttc", ttc_run), ("random", random_run)):
        table = episode_table(run)
        runs[name] = [CatalogEpisode(rrd_for(r["file"]), recording_id(r["episode_id"], r["seed"]),
                                     {"rank": i, "outcome": r["outcome"], "time_to_cross": r["time_to_cross"]})
                      for i, r in enumerate(table.iter_rows(named=True))]
    with serve(runs) as catalog:
        assert urlparse(catalog.url).hostname == "127.0.0.1"
        import rerun as rr

        client = rr.catalog.CatalogClient(catalog.url)
        segments = pl.from_arrow(client.get_dataset("random").segment_table().to_arrow_table())
        assert segments.height == 2  # the --no-rrd run, through its rebuilt .rrd files
        outcomes = segments[metric_column("outcome")].list.first().to_list()
        assert sorted(outcomes) == ["timeout", "timeout"]
        ttc = pl.from_arrow(client.get_dataset("ttc").segment_table().to_arrow_table())
        assert sorted(ttc[metric_column("outcome")].list.first().to_list()) == ["success"] * 3
        assert all("metrics" in layers for layers in ttc["rerun_layer_names"].to_list())


def test_cells_without_a_value_are_left_to_the_table_to_draw(ttc_run: Path) -> None:
    """The table draws every value quoted, "-" too, but a cell the segment has no value for as a
    plain -: a metric without a value is left out of its episode's layer, unless no episode has one
    (the column would then be missing)."""
    table = episode_table(ttc_run)
    classes, times = ["-", "belief_wrong", "-"], [None, 5.25, float("nan")]
    runs = {"ttc": [CatalogEpisode(rrd_for(r["file"]), recording_id(r["episode_id"], r["seed"]),
                                   {"rank": i, "failure_class": classes[i], "time_to_cross": times[i],
                                    "collision_with": "-", "min_pet": None})
                    for i, r in enumerate(table.iter_rows(named=True))]}
    with serve(runs, preview=False) as catalog:
        import rerun as rr

        client = rr.catalog.CatalogClient(catalog.url)
        segments = pl.from_arrow(client.get_dataset("ttc").segment_table().to_arrow_table())
    by_rank = segments.sort(segments[metric_column("rank")].list.first())
    assert by_rank[metric_column("failure_class")].to_list() == [None, ["belief_wrong"], None]
    assert by_rank[metric_column("time_to_cross")].to_list() == [None, [5.25], None]
    assert by_rank[metric_column("collision_with")].to_list() == [["-"]] * 3  # no episode has one: kept
    assert by_rank[metric_column("min_pet")].list.first().is_nan().all()


def test_browse_refuses_bad_input_in_one_line(ttc_run: Path) -> None:
    for args, message in ((["--where", "outcome = 'collision'"], "no episode of"),
                          (["--where", "bogus >"], "--where"), (["--sort", "nope"], "--sort nope")):
        result = CliRunner().invoke(app, ["browse", str(ttc_run), *args])
        assert result.exit_code == 2 and result.stderr.count("\n") == 1 and message in result.stderr, result.output


@needs_viewer
def test_browse_screenshot_shows_the_table_and_the_episodes(ttc_run: Path, random_run: Path, tmp_path: Path) -> None:
    from PIL import Image

    out = tmp_path / "browse.png"
    result = CliRunner().invoke(app, ["browse", str(ttc_run), str(random_run), "--sort", "-time_to_cross",
                                      "--preview", "--screenshot", str(out)])
    assert result.exit_code == 0, result.output
    assert "5 episodes in 2 dataset(s)" in result.stdout
    assert int(result.stdout.split(" dataset(s), ")[1].split()[0]) >= 1  # previews' episodes loaded
    image = np.asarray(Image.open(io.BytesIO(out.read_bytes())).convert("RGB"), float)
    assert image.shape[:2] == (900, 1600) and image.std() > 10
    toast = image[35:68, 1266:1591].mean()  # where notifications appear: the viewer's dark background
    assert toast < 40, toast


def test_rows_are_one_line_unless_previews_are_asked_for() -> None:
    columns = ["rank", "outcome", "time_to_cross"]
    compact = segment_table_blueprint(columns, [], preview=False)
    link = compact.table_layout.columns[0]
    assert link.source == "recording link" and link.column_type is None  # no thumbnail: the row is one line
    previewed = segment_table_blueprint(columns, [], preview=True).table_layout.columns[0]
    assert isinstance(previewed.column_type, PreviewCell)
    browse_preview = inspect.signature(browse).parameters["preview"].default
    assert browse_preview is False  # `intersect browse` shows compact rows by default


def test_previews_draw_the_junction_without_labels() -> None:
    """At thumbnail size a label covers its car: the preview's view shows none by default."""
    defaults = preview_view().defaults
    hidden = {type(d).__name__ for d in defaults if d.show_labels is not None and not d.show_labels.as_arrow_array()[0]}
    assert hidden == {"LineStrips2D", "Points2D", "Arrows2D"}  # every archetype the map draws


def test_the_table_without_previews_is_ready_without_recordings() -> None:
    # the two fields of the viewer's state that table_ready reads (the state type itself is private)
    loaded = SimpleNamespace(recordings=[], loading=[])
    assert table_ready(loaded, previews=False) and not table_ready(loaded, previews=True)
    assert not table_ready(SimpleNamespace(recordings=[], loading=["ep-00000"]), previews=False)


def test_sweep_points_are_one_dataset_each_not_a_tree() -> None:
    points = [Path(f"sweep/ttc.threshold=4.5,world.density={d}") for d in (0.2, 0.5)]
    names = dataset_names(points)
    assert len(set(names)) == 2 and not any("." in n for n in names), names


@needs_viewer
def test_browse_without_previews_does_not_wait_for_them(ttc_run: Path, tmp_path: Path,
                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """No preview, no recording loaded: the screenshot must not wait for one (it would until the
    load timeout, here made an error well short of the default)."""
    from recordings.rerun import viewer

    monkeypatch.setattr(viewer, "LOAD_TIMEOUT", 30.0)
    out = tmp_path / "compact.png"
    result = CliRunner().invoke(app, ["browse", str(ttc_run), "--screenshot", str(out)])
    assert result.exit_code == 0, result.output
    assert "3 episodes in 1 dataset(s), no previews" in result.stdout and out.read_bytes()[:4] == b"\x89PNG"


def blueprint_text(rrd: Path) -> str:
    """The .rrd's default blueprint as text: its views' names among the rest."""
    reader = rr.chunk.RrdReader(rrd)
    (store,) = reader.blueprints()
    return " ".join(str(chunk) for chunk in reader.stream(store=store).to_chunks())


@needs_viewer
def test_two_egos_in_one_view(ttc_run: Path, random_run: Path, tmp_path: Path) -> None:
    a, b = ttc_run / "episodes" / "ep-00001.mcap", random_run / "episodes" / "ep-00001.mcap"
    out = tmp_path / "two.png"
    result = CliRunner().invoke(app, ["view", str(a), str(b), "--at", "3", "--screenshot", str(out)])
    assert result.exit_code == 0, result.output
    assert "0 with reports" in result.stdout and out.read_bytes()[:4] == b"\x89PNG"
    from recordings.rerun.ghost import ghost_rrd

    ghost = read_rrd(ghost_rrd(rrd_for(a), b))
    boxes = ghost.entity("/world/ghost/ego")
    truth_b = read_episode(b, topics=("/truth",)).records("/truth")
    strip = boxes.filter(pl.col("step") == 40)["/world/ghost/ego:LineStrips2D:strips"].to_list()[0][0]
    centre = np.asarray(strip, float)[:4].mean(axis=0)
    ego_b = next(m["ego"] for m in truth_b if m["step"] == 40)
    assert centre == pytest.approx([ego_b["x"], ego_b["y"]], abs=1e-3)
    assert ghost.entity("/world/ego").height == read_rrd(rrd_for(a)).entity("/world/ego").height  # A's, whole
    assert "Root Q per action" not in blueprint_text(ghost_rrd(rrd_for(a), b))  # neither TTC nor random has Q
    other = CliRunner().invoke(app, ["view", str(a), str(ttc_run / "episodes" / "ep-00002.mcap"),
                                     "--screenshot", str(tmp_path / "x.png")])
    assert other.exit_code == 2 and "different seeds" in other.stderr


def test_decision_panel_marks_the_chosen_action() -> None:
    text = decision_markdown(7, 1.75, 2.0, {"q": [-9.0, -5.5, -3.25, -1.0], "n": [10, 20, 30, 940], "nodes": 1000},
                             (-4.0, -2.0, 0.0, 2.0))
    assert text.startswith("**+2.0 m/s²** (decision 7 at t = 1.75 s)")
    assert "| +2 **◀** | -1.00 | 940 |" in text and "| -4 | -9.00 | 10 |" in text and "nodes 1000" in text
    ttc = decision_markdown(3, 0.3, 0.0, {"phase": "waiting", "min_ttc": float("inf")}, (-4.0, -2.0, 0.0, 2.0))
    assert "- phase: waiting" in ttc and "- min_ttc: never" in ttc


def test_browse_without_a_screen_is_one_line(ttc_run: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(name, raising=False)
    result = CliRunner().invoke(app, ["browse", str(ttc_run), "--where", "outcome = 'success'"])
    assert result.exit_code == 2 and result.stderr.count("\n") == 1, result.output
    assert "viewer exited" in result.stderr and "127.0.0.1" in result.stdout


def test_string_cell_candidates_reach_the_table_as_typed(ttc_run: Path) -> None:
    """scripts/string_cells.py's evidence (no type of text cell shows without quotes) holds only if
    each candidate column arrives in the segment table with the arrow type it was logged as, and
    the table blueprint shows it as the component it names."""
    from scripts.string_cells import blueprint, candidates, serve

    with serve(ttc_run) as (url, types):
        assert urlparse(url).hostname == "127.0.0.1"
    assert types["plain"] == types["Text"] == types["EntityPath"] == "list<item: string>"
    assert (types["large"], types["view"]) == ("list<item: large_string>", "list<item: string_view>")
    assert types["dict"].startswith("list<item: dictionary<values=string")
    shown_as = {c.name: c.column_type for c in blueprint([]).table_layout.columns}
    assert shown_as == {"episode": None, **{name: c.column_type for name, c in candidates("").items()}}
