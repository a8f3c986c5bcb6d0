"""The paper's T-junction as a SUMO network, generated with the eclipse-sumo wheel's netconvert.

Main road along x (west-east), one lane each way, meeting the ego's minor road from the south at
a priority junction at the origin. Right-hand traffic: eastbound cars drive at y < 0, westbound at
y > 0; the ego waits at the stop line heading north. Networks are cached per geometry.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import tempfile
from pathlib import Path

from intersect.config import KINDS, WorldConfig

# Routes: main-road traffic goes straight through; the ego turns.
ROUTES = {
    "eastbound": ("w_in", "e_out"),
    "westbound": ("e_in", "w_out"),
    "ego_right": ("s_in", "e_out"),
    "ego_left": ("s_in", "w_out"),
}


def sumo_home() -> Path:
    import sumo

    return Path(sumo.SUMO_HOME)


def cache_dir() -> Path:
    base = os.environ.get("INTERSECT_CACHE") or os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "intersect")
    return Path(base)


def _geometry(world: WorldConfig) -> dict[str, float]:
    return {"main": world.main_road_length, "minor": world.minor_road_length,
            "lane_width": world.lane_width, "speed": world.speed_limit}


def _nodes_xml(g: dict[str, float]) -> str:
    return f"""<nodes>
  <node id="W" x="{-g['main']}" y="0" type="priority"/>
  <node id="E" x="{g['main']}" y="0" type="priority"/>
  <node id="S" x="0" y="{-g['minor']}" type="priority"/>
  <node id="C" x="0" y="0" type="priority"/>
</nodes>
"""


def _edges_xml(g: dict[str, float]) -> str:
    def edge(eid: str, a: str, b: str, priority: int) -> str:
        return (f'  <edge id="{eid}" from="{a}" to="{b}" priority="{priority}" numLanes="1" '
                f'speed="{g["speed"]}" width="{g["lane_width"]}"/>')

    rows = [edge("w_in", "W", "C", 2), edge("e_out", "C", "E", 2), edge("e_in", "E", "C", 2),
            edge("w_out", "C", "W", 2), edge("s_in", "S", "C", 1), edge("s_out", "C", "S", 1)]
    return "<edges>\n" + "\n".join(rows) + "\n</edges>\n"


def build_network(world: WorldConfig) -> Path:
    """Path of the .net.xml for this geometry, building it with netconvert if not cached."""
    g = _geometry(world)
    key = hashlib.sha256(json.dumps(g, sort_keys=True).encode()).hexdigest()[:12]
    target = cache_dir() / f"tjunction-{key}.net.xml"
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    home = sumo_home()
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        nodes, edges, out = Path(tmp, "t.nod.xml"), Path(tmp, "t.edg.xml"), Path(tmp, "t.net.xml")
        nodes.write_text(_nodes_xml(g))
        edges.write_text(_edges_xml(g))
        cmd = [str(home / "bin" / "netconvert"), "-n", str(nodes), "-e", str(edges), "-o", str(out),
               "--no-turnarounds", "true", "--offset.disable-normalization", "true",
               "--junctions.corner-detail", "8", "--no-warnings", "true"]
        env = dict(os.environ, SUMO_HOME=str(home))
        result = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
        if result.returncode != 0:
            raise RuntimeError(f"netconvert failed: {result.stderr.strip().splitlines()[-1:]}")
        os.replace(out, target)  # atomic: concurrent workers never see a half-written net
    return target


def _idm_vtype(world: WorldConfig, type_id: str, ignore_junction_foe: float) -> str:
    idm = world.idm
    # sigma: SUMO's driver imperfection, which its IDM does not use; written 0 to say so
    return (f'  <vType id="{type_id}" carFollowModel="IDM" accel="{idm.accel}" decel="{idm.decel}" '
            f'emergencyDecel="{idm.emergency_decel}" tau="{idm.tau}" minGap="{idm.min_gap}" '
            f'delta="{idm.delta}" sigma="0.0" speedFactor="{idm.speed_factor}" '
            f'speedDev="{idm.speed_dev}" length="{idm.length}" width="{idm.width}" '
            f'maxSpeed="{world.speed_limit}" actionStepLength="{idm.reaction_time}" '
            f'jmIgnoreJunctionFoeProb="{ignore_junction_foe}"/>')


def driver_types(world: WorldConfig) -> tuple[list[str], str]:
    """The main-road drivers' vTypes and the type the flows draw from: one "idm" type in today's
    world; with a mix of kinds (world.kinds) one vType per kind with a share, named by its kind,
    and a vTypeDistribution "drivers" over them (SUMO draws each vehicle's type on insertion)."""
    kinds = world.kinds
    if not kinds.mixed:
        return [_idm_vtype(world, "idm", world.idm.ignore_junction_foe_prob)], "idm"
    ignore = {"yielding": world.idm.ignore_junction_foe_prob, "blind": 1.0, "distracted": kinds.distracted_ignore}
    present = [(kind, share) for kind, share in zip(KINDS, kinds.shares(), strict=True) if share > 0.0]
    rows = [_idm_vtype(world, kind, ignore[kind]) for kind, _ in present]
    rows.append(f'  <vTypeDistribution id="drivers" vTypes="{" ".join(k for k, _ in present)}" '
                f'probabilities="{" ".join(repr(float(p)) for _, p in present)}"/>')
    return rows, "drivers"


def routes_xml(world: WorldConfig) -> str:
    """Vehicle types and the two main-road flows; the ego is added at run time.

    `world.density` is the probability that a vehicle enters the main road per second in total,
    split evenly over the two directions (the paper: "a vehicle going through the intersection")."""
    types, flow_type = driver_types(world)
    rows = ['<routes>', *types,
            f'  <vType id="ego" length="{world.ego_length}" width="{world.ego_width}" '
            f'maxSpeed="{world.speed_limit}" accel="10" decel="10" emergencyDecel="10" '
            f'minGap="0" color="1,0,0"/>']
    for name, edges in ROUTES.items():
        rows.append(f'  <route id="{name}" edges="{" ".join(edges)}"/>')
    for name in ("eastbound", "westbound"):
        rows.append(f'  <flow id="{name}" type="{flow_type}" route="{name}" begin="0" end="1000000" '
                    f'probability="{world.density / 2}" departSpeed="desired" departLane="best"/>')
    rows.append('</routes>')
    return "\n".join(rows) + "\n"
