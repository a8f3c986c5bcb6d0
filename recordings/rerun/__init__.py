"""The viewer stack: an episode as a Rerun recording (.rrd), and everything that shows one.

The writer, split by concern:

- recorder.py: `RerunRecorder` (begin / on_step / end / abort; the .part file, fsync and rename);
- scene.py: the static entities (road, lane lines, stop line, conflict zone, goal, ego path);
- entities.py: the per-step entities (ego, cars, measurements, tracks, predictions, decision, log,
  plots), one `add_<entity>` function each, built from the StepRecords at the episode's end;
- buffer.py: the column-batching buffer (`Batches`, `Series`, `EpisodeBuffer`) and its sending;
- properties.py: the application and recording ids, and the recording properties;
- shapes.py: boxes, arrows, ellipses and colours;
- private_api.py: every call into Rerun's private API, pinned to the rerun release it was written for.

The viewer stack, beside the writer: reading a .rrd back (rrd_reader.py), rebuilding one from its
.mcap (rebuild.py), the viewer's layout (blueprint.py), launching the viewer and taking screenshots
(viewer.py), two episodes in one view (ghost.py), and a run's episodes as a Rerun catalog (catalog.py).
"""
