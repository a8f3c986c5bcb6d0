"""An episode for Foxglove's 3D panel: a separate .mcap beside the recording, written from its
history, whose channels use Foxglove's own protobuf schemas (the `foxglove-sdk` package):

- /scene (foxglove.SceneUpdate): at the first step the road (kerbs, lane lines, conflict zone, stop
  and goal lines) and the obstacles, kept for the whole episode; at every step the ego and each car
  as boxes (1.5 m tall) with their ids, and at each decision the belief's 2-sigma ellipses;
- /tf (foxglove.FrameTransform): the ego's pose in the map frame at every step.

The recording itself is left as it is (its JSON channels stay the source of truth, bit for bit);
docs/recording-format.md has the channels. Message times are the episode's start (recorded
`started_at`) plus the simulation time.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from intersect.state import Belief, WorldState
from recordings.format.history import EpisodeHistory

SCENE_TOPIC, TF_TOPIC = "/scene", "/tf"
MAP_FRAME, EGO_FRAME = "map", "ego"
HEIGHT = 1.5  # m: cars drawn as boxes this tall
SIGMAS, MIN_RADIUS = 2.0, 0.6  # belief ellipses: 2 sigma, no semi-axis under 0.6 m (as the Rerun view)
EGO_RGBA, CAR_RGBA, HIT_RGBA = (0.12, 0.56, 1.0, 1.0), (0.8, 0.8, 0.8, 1.0), (1.0, 0.0, 1.0, 1.0)


def _fox() -> Any:
    try:
        import foxglove.messages as fox
    except ImportError:
        raise ImportError("Foxglove export needs the foxglove-sdk package: pip install 'intersect[foxglove]'") from None
    return fox


def _stamp(fox: Any, seconds: float) -> Any:
    ns = round(seconds * 1e9)
    return fox.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def _yaw(fox: Any, heading: float) -> Any:
    return fox.Quaternion(x=0.0, y=0.0, z=math.sin(heading / 2), w=math.cos(heading / 2))


def _pose(fox: Any, x: float, y: float, z: float = 0.0, heading: float = 0.0) -> Any:
    return fox.Pose(position=fox.Vector3(x=x, y=y, z=z), orientation=_yaw(fox, heading))


def _colour(fox: Any, rgba: tuple[float, float, float, float]) -> Any:
    return fox.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _line(fox: Any, points: np.ndarray, rgba: tuple[float, float, float, float], thickness: float = 0.15) -> Any:
    return fox.LinePrimitive(type=fox.LinePrimitiveLineType.LineStrip, pose=_pose(fox, 0.0, 0.0),
                             thickness=thickness, scale_invariant=False, color=_colour(fox, rgba),
                             points=[fox.Point3(x=float(x), y=float(y), z=0.0) for x, y in points])


def road_lines(history: EpisodeHistory) -> list[tuple[np.ndarray, tuple[float, float, float, float]]]:
    """The road's polylines in the map frame, with their colours."""
    world = history.config.world
    main, minor, lane = world.main_road_length, world.minor_road_length, world.lane_width
    path = history.ego_path
    grey, yellow, orange = (0.5, 0.5, 0.5, 1.0), (0.9, 0.9, 0.55, 1.0), (1.0, 0.47, 0.0, 1.0)
    lines = [(np.array([[-main, lane], [main, lane]]), grey),
             (np.array([[-main, -lane], [-lane, -lane], [-lane, -minor]]), grey),
             (np.array([[main, -lane], [lane, -lane], [lane, -minor]]), grey),
             (np.array([[-main, 0.0], [main, 0.0]]), yellow), (np.array([[0.0, -lane], [0.0, -minor]]), yellow),
             (np.array([[-lane, -lane], [lane, -lane], [lane, lane], [-lane, lane], [-lane, -lane]]), orange)]
    for s, rgba in ((0.0, (1.0, 1.0, 1.0, 1.0)), (path.s_goal, (0.24, 0.78, 0.24, 1.0))):
        x, y, heading = path.pose(s)
        nx, ny = -math.sin(heading) * lane / 2, math.cos(heading) * lane / 2
        lines.append((np.array([[x - nx, y - ny], [x + nx, y + ny]]), rgba))
    lines.append((np.stack([path.x, path.y], axis=1), EGO_RGBA))
    return lines


def static_entities(fox: Any, history: EpisodeHistory, t0: float) -> list[Any]:
    """The road and the obstacles, drawn for the whole episode (lifetime 0: until replaced)."""
    road = fox.SceneEntity(timestamp=_stamp(fox, t0), frame_id=MAP_FRAME, id="road", frame_locked=False,
                           lines=[_line(fox, points, rgba, 0.12) for points, rgba in road_lines(history)])
    out = [road]
    for ob in history.obstacles:
        corners = np.asarray(ob.corners, float).reshape(-1, 2)
        closed = np.vstack([corners, corners[:1]])
        out.append(fox.SceneEntity(timestamp=_stamp(fox, t0), frame_id=MAP_FRAME, id=f"obstacle/{ob.id}",
                                   frame_locked=False, lines=[_line(fox, closed, (0.55, 0.35, 0.2, 1.0), 0.3)]))
    return out


def _box(fox: Any, x: float, y: float, heading: float, length: float, width: float,
         rgba: tuple[float, float, float, float]) -> Any:
    return fox.CubePrimitive(pose=_pose(fox, x, y, HEIGHT / 2, heading),
                             size=fox.Vector3(x=length, y=width, z=HEIGHT), color=_colour(fox, rgba))


def _label(fox: Any, x: float, y: float, text: str) -> Any:
    return fox.TextPrimitive(pose=_pose(fox, x, y, HEIGHT + 0.8), billboard=True, font_size=14.0,
                             scale_invariant=True, color=_colour(fox, (1.0, 1.0, 1.0, 1.0)), text=text)


def step_entities(fox: Any, world: WorldState, stamp: Any, hit: str | None) -> list[Any]:
    """The ego and every car at one step, each an entity of its own (a box and its id)."""
    e = world.ego
    out = [fox.SceneEntity(timestamp=stamp, frame_id=MAP_FRAME, id="ego", frame_locked=False,
                           cubes=[_box(fox, e.x, e.y, e.heading, e.length, e.width, EGO_RGBA)],
                           texts=[_label(fox, e.x, e.y, "ego")])]
    for c in world.cars:
        rgba = HIT_RGBA if c.id == hit else CAR_RGBA
        out.append(fox.SceneEntity(timestamp=stamp, frame_id=MAP_FRAME, id=f"car/{c.id}", frame_locked=False,
                                   cubes=[_box(fox, c.x, c.y, c.heading, c.length, c.width, rgba)],
                                   texts=[_label(fox, c.x, c.y, c.id)]))
    return out


def belief_entity(fox: Any, belief: Belief, stamp: Any) -> Any:
    """Each track's 2-sigma position ellipse (no semi-axis under MIN_RADIUS), as one entity."""
    angle = np.linspace(0.0, 2 * math.pi, 33)
    lines = []
    for k in belief.tracks:
        cov = np.asarray(k.cov)[[0, 3]][:, [0, 3]]
        values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
        radii = np.maximum(SIGMAS * np.sqrt(np.clip(values, 0.0, None)), MIN_RADIUS)
        ring = (vectors @ (radii[:, None] * np.stack([np.cos(angle), np.sin(angle)]))).T + [k.mean[0], k.mean[3]]
        lines.append(_line(fox, ring, (0.16, 0.47, 1.0, 1.0), 0.1))
    return fox.SceneEntity(timestamp=stamp, frame_id=MAP_FRAME, id="belief", frame_locked=False, lines=lines)


def write_scene(history: EpisodeHistory, out: Path) -> Path:
    """The Foxglove scene of one episode to `out` (a temporary file, then a rename: whole or absent)."""
    import os
    import tempfile

    from mcap.writer import CompressionType, Writer

    fox = _fox()
    t0 = float(history.header_fields["started_at"])
    hit = next((e.other_id for e in history.events if e.kind == "collision"), None)
    beliefs = history.beliefs
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.")
    try:
        with os.fdopen(fd, "wb") as f:
            writer = Writer(f, compression=CompressionType.ZSTD)
            writer.start(profile="", library="intersect")
            channels = {}
            for topic, kind in ((SCENE_TOPIC, fox.SceneUpdate), (TF_TOPIC, fox.FrameTransform)):
                schema = kind.get_schema()
                sid = writer.register_schema(name=schema.name, encoding=schema.encoding, data=schema.data)
                channels[topic] = writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
            for world in history.truth:
                stamp, ns = _stamp(fox, t0 + world.t), round((t0 + world.t) * 1e9)
                entities = step_entities(fox, world, stamp, hit if world is history.truth[-1] else None)
                if world.step == history.truth[0].step:
                    entities = static_entities(fox, history, t0) + entities
                if world.step in beliefs:
                    entities.append(belief_entity(fox, beliefs[world.step], stamp))
                gone = [fox.SceneEntityDeletion(timestamp=stamp, type=fox.SceneEntityDeletionType.MatchingId,
                                                id=i) for i in _departed(history, world)]
                update = fox.SceneUpdate(deletions=gone, entities=entities)
                writer.add_message(channels[SCENE_TOPIC], log_time=ns, publish_time=ns, data=update.encode())
                e = world.ego
                tf = fox.FrameTransform(timestamp=stamp, parent_frame_id=MAP_FRAME, child_frame_id=EGO_FRAME,
                                        translation=fox.Vector3(x=e.x, y=e.y, z=0.0),
                                        rotation=_yaw(fox, e.heading))
                writer.add_message(channels[TF_TOPIC], log_time=ns, publish_time=ns, data=tf.encode())
            writer.finish()
        os.replace(tmp, out)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return out


def _departed(history: EpisodeHistory, world: WorldState) -> list[str]:
    """The cars of the previous step that are gone at this one (their entities deleted)."""
    index = world.step - history.truth[0].step
    if index <= 0:
        return []
    before = {c.id for c in history.truth[index - 1].cars}
    return [f"car/{i}" for i in sorted(before - {c.id for c in world.cars})]
