"""The format: what a recording is, at the bottom of `recordings`.

- `schema`: the MCAP topics and their JSON Schemas (docs/recording-format.md);
- `codec`: every topic and the header in both directions, side by side;
- `history`: `EpisodeHistory`, the one typed view of an episode that every reader takes;
- `mcap_reader`, `mcap_writer`: the .mcap file, read (indexed, damage named) and written;
- `interactions`: which cars are held up by the ego (derived from /truth, recorded as /interaction);
- `provenance`: the software and path a recording names;
- `memory`: a recorder that keeps an episode in memory;
- `run`, `lock`: the run directory's layout, manifest and lock.

Nothing here imports the viewer stack (`recordings.rerun`) or the runner (`recordings.runner`);
both import from here (tests/test_layers.py holds it).
"""
