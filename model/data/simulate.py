"""Simulated INTERACTION-layout data from highway-env (no licence): intersection, roundabout and merge scenes.

highway-env supplies the road networks and its own traffic models (IDM longitudinal, MOBIL lane changes, the
intersection's right-of-way rules). We drive it directly (no ego, no rendering): vehicles spawn at random on the
entry lanes (Poisson arrivals, seeded), each with a random destination, so a car approaching a junction has several
truly possible futures. Every 0.1 s the state of each car is recorded (y mirrored: highway-env's screen axes would
otherwise give left-hand traffic). Output, read by the same readers as the real
data:
    <out>/maps/<Name>.osm                         lanelet2-style OSM (lanelets with left/right boundary ways; fake
                                                  lat/lon that project back to the local frame with UTM zone 31)
    <out>/train/<Name>/vehicle_tracks_NNN.csv     INTERACTION v1 columns, one file per `recording_s` of traffic
"""

from __future__ import annotations

import csv
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from model.data.lanelet2 import unproject_xy

OFFSET_M = np.array([1000.0, 1000.0])  # shift highway-env coordinates into INTERACTION-like map coordinates
MIRROR = np.array([1.0, -1.0])  # highway-env's y axis points down (screen): flip it so traffic keeps right
SUBSTEPS = 2  # simulation at 20 Hz, recorded at 10 Hz
DT_S = 0.1
WARMUP_S = 20.0
RECORDING_S = 60.0


@dataclass(frozen=True)
class ScenarioSpec:
    env_id: str
    name: str  # map / folder name
    entries: tuple[tuple[str, str, int], ...]  # spawn lanes
    destinations: tuple[str, ...]  # route end nodes
    arrivals_per_s: float  # per entry lane
    speed_mps: tuple[float, float]  # spawn speed mean, std


SCENARIOS: dict[str, ScenarioSpec] = {
    "intersection": ScenarioSpec("intersection-v0", "Sim_Intersection",
                                 tuple((f"o{i}", f"ir{i}", 0) for i in range(4)),
                                 tuple(f"o{i}" for i in range(4)), 0.12, (8.0, 1.0)),
    "roundabout": ScenarioSpec("roundabout-v0", "Sim_Roundabout",
                               (("ser", "ses", 0), ("eer", "ees", 0), ("ner", "nes", 0), ("wer", "wes", 0)),
                               ("sxr", "exr", "nxr", "wxr"), 0.12, (9.0, 2.0)),
    "merge": ScenarioSpec("merge-v0", "Sim_Merge", (("a", "b", 0), ("a", "b", 1), ("j", "k", 0)),
                          ("d",), 0.25, (22.0, 3.0)),
}


def _make_road(spec: ScenarioSpec, seed: int):
    import gymnasium as gym
    import highway_env  # noqa: F401  (registers the environments)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make(spec.env_id)
        env.reset(seed=seed)
    road = env.unwrapped.road
    road.vehicles.clear()
    return env, road


def _spawn(road, spec: ScenarioSpec, rng: np.random.Generator, entry: tuple[str, str, int]):
    from highway_env.vehicle.behavior import IDMVehicle

    lane = road.network.get_lane(entry)
    pos = lane.position(2.0, 0.0)
    if any(np.linalg.norm(v.position - pos) < 15.0 for v in road.vehicles):
        return None
    speed = max(2.0, rng.normal(*spec.speed_mps))
    vehicle = IDMVehicle(road, pos, heading=lane.heading_at(2.0), speed=speed)
    vehicle.LENGTH = float(rng.uniform(4.2, 5.2))  # per-instance size (class default 5 x 2 m)
    vehicle.WIDTH = float(rng.uniform(1.75, 2.0))
    vehicle.target_speed = speed * float(rng.uniform(0.9, 1.2))
    own = entry[0].rstrip("0123456789")[:1] if spec.name == "Sim_Roundabout" else None
    choices = [d for d in spec.destinations if own is None or not d.startswith(own)]
    if spec.name == "Sim_Intersection":
        choices = [d for d in spec.destinations if d != entry[0]]
    vehicle.plan_route_to(str(rng.choice(choices)))
    vehicle.randomize_behavior()  # IDM parameters drawn from road.np_random (seeded through env.reset)
    road.vehicles.append(vehicle)
    return vehicle


def _leaving(vehicle, spec: ScenarioSpec) -> bool:
    lane = vehicle.lane
    s = lane.local_coordinates(vehicle.position)[0]
    return (vehicle.lane_index[1] in spec.destinations and s >= lane.length - 5.0) or vehicle.crashed


def _simulate_rows(spec: ScenarioSpec, seconds: float, seed: int, warmup_s: float = WARMUP_S) -> list[tuple]:
    """Run the traffic; return rows (track_id, t_index, x, y, vx, vy, psi, length, width) after the warm-up."""
    rng = np.random.default_rng(seed)
    env, road = _make_road(spec, seed)
    ids: dict = {}  # vehicle object -> track id
    rows = []
    n_frames = int(round((warmup_s + seconds) / DT_S))
    warm = int(round(warmup_s / DT_S))
    next_id = 1
    for frame in range(n_frames):
        for entry in spec.entries:
            if rng.uniform() < spec.arrivals_per_s * DT_S:
                vehicle = _spawn(road, spec, rng, entry)
                if vehicle is not None:
                    ids[vehicle] = next_id  # keyed by the object itself: id() values are reused after removal
                    next_id += 1
        for _ in range(SUBSTEPS):
            road.act()
            road.step(DT_S / SUBSTEPS)
        road.vehicles = [v for v in road.vehicles if not _leaving(v, spec)]
        if frame < warm:
            continue
        for v in road.vehicles:
            x, y = v.position * MIRROR + OFFSET_M
            vx, vy = v.velocity * MIRROR
            psi = (-v.heading + math.pi) % (2 * math.pi) - math.pi
            rows.append((ids[v], frame - warm, x, y, vx, vy, psi, v.LENGTH, v.WIDTH))
    env.close()
    return rows


def _write_tracks(rows: list[tuple], folder: Path, recording_frames: int) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    chunks: dict[int, list[tuple]] = {}
    for r in rows:
        chunks.setdefault(r[1] // recording_frames, []).append(r)
    for c in sorted(chunks):
        path = folder / f"vehicle_tracks_{c:03d}.csv"
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y", "vx", "vy", "psi_rad",
                        "length", "width"])
            for tid, t, x, y, vx, vy, psi, length, width in sorted(chunks[c], key=lambda r: (r[0], r[1])):
                frame = t - c * recording_frames + 1
                w.writerow([tid, frame, 100 * frame, "car", f"{x:.3f}", f"{y:.3f}", f"{vx:.3f}", f"{vy:.3f}",
                            f"{psi:.3f}", f"{length:.2f}", f"{width:.2f}"])
        paths.append(path)
    return paths


_LINE_TAGS = {0: {"type": "virtual"}, 1: {"type": "line_thin", "subtype": "dashed"},
              2: {"type": "line_thin", "subtype": "solid"}, 3: {"type": "curbstone", "subtype": "high"}}


def write_map(road, path: Path, step_m: float = 2.0) -> Path:
    """Write every lane of a highway-env road network as a lanelet with left/right boundary ways."""
    nodes: list[np.ndarray] = []
    ways: list[tuple[int, list[int], dict]] = []
    relations: list[tuple[int, int, int]] = []
    next_id = [1000]

    def new_id() -> int:
        next_id[0] += 1
        return next_id[0]

    node_ids: list[int] = []
    for _from, tos in road.network.graph.items():
        for _to, lanes in tos.items():
            for lane in lanes:
                s = np.linspace(0.0, lane.length, max(2, int(np.ceil(lane.length / step_m)) + 1))
                way_ids = []
                for side, lat_sign in ((0, -1.0), (1, 1.0)):
                    pts = np.array([lane.position(si, lat_sign * lane.width_at(si) / 2) for si in s]) * MIRROR
                    pts = pts + OFFSET_M  # lateral -w/2 is the left side once the y axis is flipped
                    refs = []
                    for p in pts:
                        nid = new_id()
                        nodes.append(p)
                        node_ids.append(nid)
                        refs.append(nid)
                    wid = new_id()
                    ways.append((wid, refs, _LINE_TAGS.get(int(lane.line_types[side]), _LINE_TAGS[0])))
                    way_ids.append(wid)
                relations.append((new_id(), way_ids[0], way_ids[1]))
    lat, lon = unproject_xy(np.asarray(nodes))
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as fh:
        fh.write('<?xml version="1.0"?>\n<osm version="0.6" generator="lanelet2">\n')
        for nid, la, lo in zip(node_ids, lat, lon, strict=True):
            fh.write(f'  <node id="{nid}" visible="true" version="1" lat="{la:.11f}" lon="{lo:.11f}" />\n')
        for wid, refs, tags in ways:
            fh.write(f'  <way id="{wid}" visible="true" version="1">\n')
            fh.writelines(f'    <nd ref="{r}" />\n' for r in refs)
            fh.writelines(f"    <tag k={quoteattr(k)} v={quoteattr(v)} />\n" for k, v in tags.items())
            fh.write("  </way>\n")
        for rid, left, right in relations:
            fh.write(f'  <relation id="{rid}" visible="true" version="1">\n'
                     f'    <member type="way" ref="{left}" role="left" />\n'
                     f'    <member type="way" ref="{right}" role="right" />\n'
                     '    <tag k="type" v="lanelet" />\n    <tag k="subtype" v="road" />\n'
                     '    <tag k="location" v="urban" />\n    <tag k="one_way" v="yes" />\n  </relation>\n')
        fh.write("</osm>\n")
    return path


def simulate(out_dir, minutes: float, seed: int, scenarios=("intersection", "roundabout", "merge"),
             recording_s: float = RECORDING_S, warmup_s: float = WARMUP_S) -> dict:
    """Simulate `minutes` of traffic per scenario and write maps and recordings under out_dir.

    Each scenario runs `warmup_s` unrecorded seconds first (the roads start empty), then is cut into files of
    `recording_s`. Returns a summary: per scenario the files, tracks and rows written.
    """
    out_dir = Path(out_dir)
    summary: dict = {"out": str(out_dir), "seed": seed, "minutes": minutes, "scenarios": {}}
    for k, name in enumerate(scenarios):
        if name not in SCENARIOS:
            raise ValueError(f"unknown scenario {name!r} (choose from {list(SCENARIOS)})")
        spec = SCENARIOS[name]
        sub_seed = int(np.random.SeedSequence([seed, k]).generate_state(1)[0])
        rows = _simulate_rows(spec, 60.0 * minutes, sub_seed, warmup_s)
        env, road = _make_road(spec, sub_seed)
        write_map(road, out_dir / "maps" / f"{spec.name}.osm")
        env.close()
        files = _write_tracks(rows, out_dir / "train" / spec.name, int(round(recording_s / DT_S)))
        summary["scenarios"][name] = {"map": spec.name, "files": len(files), "rows": len(rows),
                                      "tracks": len({r[0] for r in rows})}
    return summary
