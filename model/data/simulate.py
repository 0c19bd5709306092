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
    <out>/train/<Name>/vehicle_tracks_NNN_routes.json   sidecar: per car the route drawn and the stated
                                                  probabilities it was drawn from (`ROUTE_PROBS`)
    <out>/train/<Name>/vehicle_tracks_NNN_alternatives.npz   with known_truth, for the last `test_files`
                                                  recordings: per (car, t0) the true alternative futures, one per
                                                  still possible route, with their probabilities (`alternatives`)

Known truth (docs/data.md, "Simulated known truth"): every approach states its route probabilities (`ROUTE_PROBS`:
straight / left / right at the intersection and the roundabout, keep / change lane on the merge's highway lanes, the
on-ramp always merges). A car draws its route from them with the seeded generator. For test samples the scene is
forked at t0 (the road with every car, and the generator that drives later arrivals, deep-copied) and the same car is
rolled out F frames once per route still possible at t0, with its new plan; everything else is unchanged. highway-env's
IDM/MOBIL dynamics are deterministic given the state, so the fork along the observed route reproduces the recorded
future exactly, and one rollout per route is the whole conditional distribution given the full state. That state
includes each car's hidden behaviour (IDM target speed and exponent, drawn at spawn; `redraw_hidden`), which no
recording shows: given only what a predictor sees, the future along a route is spread further
(`benchmarks.known_truth_noise` measures how far).
"""

from __future__ import annotations

import copy
import csv
import json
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


ROUTES_FORMAT = 1
# Stated route probabilities per approach (entry lanes in ScenarioSpec.entries order). Turn labels are geometric in
# the recorded (mirrored, right-hand traffic) frame: the heading change from the entry lane to the exit lane.
ROUTE_PROBS: dict[str, tuple[dict[str, float], ...]] = {
    "intersection": ({"straight": 0.5, "left": 0.3, "right": 0.2}, {"straight": 0.6, "left": 0.1, "right": 0.3},
                     {"straight": 0.4, "left": 0.4, "right": 0.2}, {"straight": 0.3, "left": 0.25, "right": 0.45}),
    "roundabout": ({"straight": 0.5, "left": 0.3, "right": 0.2}, {"straight": 0.3, "left": 0.2, "right": 0.5},
                   {"straight": 0.3, "left": 0.4, "right": 0.3}, {"straight": 0.7, "left": 0.2, "right": 0.1}),
    # highway lane 0 / lane 1 (next to the on-ramp): the stated lane-change share, taken on entering the merge zone
    "merge": ({"keep": 0.85, "change": 0.15}, {"keep": 0.65, "change": 0.35}, {"merge": 1.0}),
}
MERGE_CHANGE_EDGE = ("b", "c")  # a merge-highway car that draws "change" switches lanes on entering this edge
# A route is forked only where it parts from the observed one within reach over the horizon:
# distance to the branch <= v T + a T^2 / 2 + margin (IDM's acceleration stays below 3 m/s^2 here)
# A car stopped for longer than this leaves the scene (its track ends), as SUMO's time-to-teleport does: highway-env's
# yield rules can deadlock the intersection (at 4 simulated minutes the share of stopped car-frames per 30 s recording
# grew 9 %, 51 %, 76 %, 91 % ... 100 %: a frozen junction), which made most of its samples stationary.
STUCK_S = 20.0
STOPPED_MPS = 0.5
REACH_ACCEL_MPS2 = 3.0
REACH_MARGIN_M = 5.0
# A car's hidden behaviour (never in the recordings): its IDM target speed is its spawn speed times a factor drawn
# from this range, its IDM exponent DELTA is drawn from highway-env's DELTA_RANGE (randomize_behavior)
TARGET_SPEED_FACTOR = (0.9, 1.2)


@dataclass(frozen=True)
class ScenarioSpec:
    env_id: str
    name: str  # map / folder name
    entries: tuple[tuple[str, str, int], ...]  # spawn lanes
    destinations: tuple[str, ...]  # route end nodes
    arrivals_per_s: float  # per entry lane
    speed_mps: tuple[float, float]  # spawn speed mean, std


SCENARIO_OF_MAP = {"Sim_Intersection": "intersection", "Sim_Roundabout": "roundabout", "Sim_Merge": "merge"}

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


def _route_vehicle_class():
    from highway_env.vehicle.behavior import IDMVehicle

    class RouteIDMVehicle(IDMVehicle):
        """IDM vehicle that follows a drawn route; on the merge highway its one lane change is planned, not MOBIL's."""

        planned_change: bool | None = None  # None: MOBIL decides (junctions, on-ramp); True/False: merge highway

        def act(self, action=None):
            if self.planned_change and self.lane_index[:2] == MERGE_CHANGE_EDGE and self.lane_index[2] in (0, 1):
                if self.target_lane_index == self.lane_index:
                    self.target_lane_index = (*MERGE_CHANGE_EDGE, 1 - self.lane_index[2])
                    self.planned_change = False  # done
            super().act(action)

    return RouteIDMVehicle


_VEHICLE_CLASS = None


def _vehicle_class():
    global _VEHICLE_CLASS  # noqa: PLW0603  (a class built once, after highway-env is imported lazily)
    if _VEHICLE_CLASS is None:
        _VEHICLE_CLASS = _route_vehicle_class()
    return _VEHICLE_CLASS


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def route_table(road, spec: ScenarioSpec, scenario: str) -> list[dict[str, dict]]:
    """Per entry: route label -> {"p": stated probability, "dest": end node, "edges": [(from, to), ...]}.

    Junction labels come from the geometry: heading change (recorded frame) from the entry lane to the destination's
    last lane, > +45 deg left, < -45 deg right, else straight. Merge routes share the single destination.
    """
    net = road.network
    table = []
    for k, entry in enumerate(spec.entries):
        probs = ROUTE_PROBS[scenario][k]
        if scenario == "merge":
            path = net.shortest_path(entry[1], spec.destinations[0])
            edges = [entry[:2]] + [(path[i], path[i + 1]) for i in range(len(path) - 1)]
            table.append({r: {"p": p, "dest": spec.destinations[0], "edges": edges} for r, p in probs.items()})
            continue
        h_in = net.get_lane(entry).heading_at(0.0)
        routes: dict[str, dict] = {}
        for dest in spec.destinations:
            if dest == entry[0] or (scenario == "roundabout" and dest[0] == entry[0][0]):
                continue
            path = net.shortest_path(entry[1], dest)
            if len(path) < 2:
                continue
            exit_lane = net.get_lane((path[-2], path[-1], 0))
            turn = -_wrap(exit_lane.heading_at(exit_lane.length) - h_in)  # minus: the recorded frame is mirrored
            label = "left" if turn > math.pi / 4 else "right" if turn < -math.pi / 4 else "straight"
            if label in routes:
                raise ValueError(f"{scenario} entry {entry}: two destinations are both {label!r}")
            edges = [entry[:2]] + [(path[i], path[i + 1]) for i in range(len(path) - 1)]
            routes[label] = {"p": probs[label], "dest": dest, "edges": edges}
        if set(routes) != set(probs):
            raise ValueError(f"{scenario} entry {entry}: routes {sorted(routes)} != stated {sorted(probs)}")
        table.append(routes)
    return table


def draw_route(routes: dict[str, dict], rng: np.random.Generator) -> str:
    """One route label drawn with the stated probabilities (labels in sorted order, one uniform draw)."""
    labels = sorted(routes)
    p = np.asarray([routes[r]["p"] for r in labels], dtype=np.float64)
    return labels[int(np.searchsorted(np.cumsum(p / p.sum()), rng.uniform(), side="right").clip(0, len(p) - 1))]


def _apply_route(vehicle, routes: dict[str, dict], label: str, scenario: str) -> None:
    vehicle.plan_route_to(routes[label]["dest"])
    if scenario == "merge" and label in ("keep", "change"):
        vehicle.enable_lane_change = False
        vehicle.planned_change = label == "change"


def _spawn(road, spec: ScenarioSpec, rng: np.random.Generator, entry: tuple[str, str, int],
           routes: dict[str, dict], scenario: str):
    lane = road.network.get_lane(entry)
    pos = lane.position(2.0, 0.0)
    if any(np.linalg.norm(v.position - pos) < 15.0 for v in road.vehicles):
        return None, None
    speed = max(2.0, rng.normal(*spec.speed_mps))
    vehicle = _vehicle_class()(road, pos, heading=lane.heading_at(2.0), speed=speed)
    vehicle.LENGTH = float(rng.uniform(4.2, 5.2))  # per-instance size (class default 5 x 2 m)
    vehicle.WIDTH = float(rng.uniform(1.75, 2.0))
    vehicle.spawn_speed_mps = speed  # hidden, like the factor drawn from it: what redraw_hidden starts from
    vehicle.target_speed = speed * float(rng.uniform(*TARGET_SPEED_FACTOR))
    label = draw_route(routes, rng)
    _apply_route(vehicle, routes, label, scenario)
    vehicle.randomize_behavior()  # IDM parameters drawn from road.np_random (seeded through env.reset)
    road.vehicles.append(vehicle)
    return vehicle, label


def _leaving(vehicle, spec: ScenarioSpec) -> bool:
    lane = vehicle.lane
    s = lane.local_coordinates(vehicle.position)[0]
    return (vehicle.lane_index[1] in spec.destinations and s >= lane.length - 5.0) or vehicle.crashed


class _Traffic:
    """The live road plus everything that drives it; deep-copied as a whole to fork the scene."""

    def __init__(self, road, spec: ScenarioSpec, scenario: str, rng: np.random.Generator):
        self.road, self.spec, self.scenario, self.rng = road, spec, scenario, rng
        self.table = route_table(road, spec, scenario)
        self.ids: dict = {}  # vehicle object -> track id (keyed by the object: id() values are reused)
        self.entry_of: dict = {}  # vehicle -> entry index
        self.route_of: dict = {}  # vehicle -> drawn route label
        self.stopped_s: dict = {}  # vehicle -> seconds it has been stopped on end (cleared when it moves)
        self.next_id = 1

    def frame(self, keep=None) -> None:
        """One recorded frame: arrivals, SUBSTEPS of IDM/MOBIL, departures (`keep` is never removed)."""
        for k, entry in enumerate(self.spec.entries):
            if self.rng.uniform() < self.spec.arrivals_per_s * DT_S:
                vehicle, label = _spawn(self.road, self.spec, self.rng, entry, self.table[k], self.scenario)
                if vehicle is not None:
                    self.ids[vehicle], self.entry_of[vehicle], self.route_of[vehicle] = self.next_id, k, label
                    self.next_id += 1
        for _ in range(SUBSTEPS):
            self.road.act()
            self.road.step(DT_S / SUBSTEPS)
        for v in self.road.vehicles:
            self.stopped_s[v] = self.stopped_s.get(v, 0.0) + DT_S if v.speed < STOPPED_MPS else 0.0
        alive = [v for v in self.road.vehicles
                 if v is keep or not (_leaving(v, self.spec) or self.stopped_s.get(v, 0.0) > STUCK_S)]
        if len(alive) < len(self.road.vehicles):  # forget departed cars (a fork deep-copies these tables)
            gone = [v for v in self.road.vehicles if not any(v is a for a in alive)]
            for v in gone:
                for table in (self.ids, self.entry_of, self.route_of, self.stopped_s):
                    table.pop(v, None)
        self.road.vehicles = alive

    def possible_routes(self, vehicle) -> list[str]:
        """Routes still open to `vehicle` at this instant: its current road edge lies on the route (junctions), or
        it has not yet reached the merge zone (merge highway); the drawn route always."""
        routes = self.table[self.entry_of[vehicle]]
        edge = vehicle.lane_index[:2]
        if self.scenario == "merge":
            open_ = [r for r in routes if edge == self.spec.entries[self.entry_of[vehicle]][:2]]
        else:
            open_ = [r for r, info in routes.items() if edge in info["edges"]]
        return sorted(set(open_) | {self.route_of[vehicle]})

    def branch_distance_m(self, vehicle, a: str, b: str) -> float:
        """Road distance from `vehicle` to where routes `a` and `b` part (0 when it is past that point)."""
        routes = self.table[self.entry_of[vehicle]]
        ea, eb = routes[a]["edges"], routes[b]["edges"]
        if self.scenario == "merge":  # same road edges; the lane change happens on entering the merge zone
            shared = ea[: ea.index(MERGE_CHANGE_EDGE)] if MERGE_CHANGE_EDGE in ea else []
        else:
            shared = []
            for x, y in zip(ea, eb, strict=False):
                if x != y:
                    break
                shared.append(x)
        edge = vehicle.lane_index[:2]
        if edge not in shared:
            return 0.0
        net = self.road.network
        lane = net.get_lane(vehicle.lane_index)
        dist = lane.length - lane.local_coordinates(vehicle.position)[0]
        return float(dist + sum(net.get_lane((*e, 0)).length for e in shared[shared.index(edge) + 1 :]))

    def replan(self, vehicle, label: str) -> None:
        """Give `vehicle` the plan of route `label` from where it is now."""
        routes = self.table[self.entry_of[vehicle]]
        vehicle.plan_route_to(routes[label]["dest"])
        if self.scenario == "merge" and label in ("keep", "change"):
            vehicle.enable_lane_change = False
            if vehicle.lane_index[:2] == self.spec.entries[self.entry_of[vehicle]][:2]:
                vehicle.planned_change = label == "change"
        self.route_of[vehicle] = label


def _state(v) -> tuple[float, float, float, float, float]:
    x, y = v.position * MIRROR + OFFSET_M
    vx, vy = v.velocity * MIRROR
    return float(x), float(y), float(vx), float(vy), _wrap(-v.heading)


HIDDEN = ("target_speed", "delta")  # a car's hidden behaviour: IDM target speed and exponent, drawn at spawn


def redraw_hidden(vehicle, rng: np.random.Generator, which: tuple[str, ...] = HIDDEN) -> None:
    """Draw `vehicle`'s hidden behaviour (`which` of HIDDEN) again from its priors: the IDM target speed (spawn speed
    x TARGET_SPEED_FACTOR) and the IDM exponent DELTA; everything a recording shows (state, size, route) is kept."""
    unknown = set(which) - set(HIDDEN)
    if unknown or not which:
        raise ValueError(f"which: choose among {HIDDEN}, got {which}")
    if "target_speed" in which:
        vehicle.target_speed = vehicle.spawn_speed_mps * float(rng.uniform(*TARGET_SPEED_FACTOR))
    if "delta" in which:
        vehicle.DELTA = float(rng.uniform(*vehicle.DELTA_RANGE))


def fork_rollout(traffic: _Traffic, vehicle, label: str | None, frames: int,
                 hidden_rng: np.random.Generator | None = None, which: tuple[str, ...] = HIDDEN) -> np.ndarray:
    """Copy the scene (road, every car, the arrival generator), give `vehicle` route `label` (None: keep its plan),
    with `hidden_rng` also its hidden behaviour (`which`) drawn again (redraw_hidden), and roll out `frames` frames;
    returns its recorded states (frames, 5): x, y, vx, vy, psi (recorded frame)."""
    memo = {id(traffic.road.network): traffic.road.network}  # the road network never changes: share it
    twin, car = copy.deepcopy((traffic, vehicle), memo)
    if label is not None:
        twin.replan(car, label)
    if hidden_rng is not None:
        redraw_hidden(car, hidden_rng, which)
    out = np.empty((frames, 5))
    for f in range(frames):
        twin.frame(keep=car)
        out[f] = _state(car)
    return out


@dataclass
class SimulationRun:
    rows: list[tuple]  # (track_id, t_index, x, y, vx, vy, psi, length, width) after the warm-up
    cars: dict[int, dict]  # track id -> entry, route, destination, stated probabilities
    alternatives: list[dict]  # per (track, t0): routes, stated and conditional probabilities, futures
    stated: list[dict]  # per entry: lane, {route: p}


def _simulate_rows(spec: ScenarioSpec, seconds: float, seed: int, warmup_s: float = WARMUP_S,
                   scenario: str | None = None, alternatives_from_t: int | None = None,
                   recording_frames: int = int(round(RECORDING_S / DT_S)), stride: int = 10,
                   history_frames: int = 10, future_frames: int = 30, redraws: int = 0,
                   which: tuple[str, ...] = HIDDEN) -> SimulationRun:
    """Run the traffic; with `alternatives_from_t` fork every car at the t0 grid of the recordings from that frame on
    (t0 with frame_id % stride == 0 and a full history and future inside its recording file). With `redraws`, every
    forked route (the observed one included) is also rolled out that many times with the car's hidden behaviour
    drawn again (`which` of HIDDEN; `redrawn`: route -> (redraws, F, 5); generator seeded by (seed, track, t0)),
    and `hidden` keeps the car's speed and own target speed at t0; the recordings and the alternatives themselves do
    not change."""
    scenario = scenario or SCENARIO_OF_MAP[spec.name]
    env, road = _make_road(spec, seed)
    traffic = _Traffic(road, spec, scenario, np.random.default_rng(seed))
    rows = []
    cars: dict[int, dict] = {}
    first_t: dict[int, int] = {}
    alts: list[dict] = []
    n_frames = int(round((warmup_s + seconds) / DT_S))
    warm = int(round(warmup_s / DT_S))
    horizon_s = future_frames * DT_S
    for frame in range(n_frames):
        traffic.frame()
        if frame < warm:
            continue
        t = frame - warm
        for v in traffic.road.vehicles:
            tid = traffic.ids[v]
            x, y, vx, vy, psi = _state(v)
            rows.append((tid, t, x, y, vx, vy, psi, v.LENGTH, v.WIDTH))
            first_t.setdefault(tid, t)
            if tid not in cars:
                k = traffic.entry_of[v]
                routes = traffic.table[k]
                cars[tid] = {"entry": k, "route": traffic.route_of[v], "destination": routes[traffic.route_of[v]]
                             ["dest"], "probabilities": {r: info["p"] for r, info in sorted(routes.items())}}
        if alternatives_from_t is None or t < alternatives_from_t:
            continue
        c = t // recording_frames
        if (t - c * recording_frames + 1) % stride or t + future_frames > (c + 1) * recording_frames - 1:
            continue
        for v in list(traffic.road.vehicles):
            tid = traffic.ids[v]
            if max(first_t[tid], c * recording_frames) > t - history_frames + 1:
                continue
            open_ = traffic.possible_routes(v)
            stated = traffic.table[traffic.entry_of[v]]
            observed = traffic.route_of[v]
            # a route that parts from the observed one beyond the car's reach within the horizon shares its future
            reach_m = v.speed * horizon_s + 0.5 * REACH_ACCEL_MPS2 * horizon_s**2 + REACH_MARGIN_M
            forked = [r for r in open_ if r != observed and traffic.branch_distance_m(v, observed, r) <= reach_m]
            futures = {r: fork_rollout(traffic, v, r, future_frames) if r in forked else None for r in open_}
            total = sum(stated[r]["p"] for r in open_)
            alts.append({"track_id": tid, "t": t, "observed": observed, "routes": open_, "forked": forked,
                         "stated": [stated[r]["p"] for r in open_], "prob": [stated[r]["p"] / total for r in open_],
                         "futures": futures})
            if redraws:
                hidden_rng = np.random.default_rng([seed, tid, t])
                alts[-1]["redrawn"] = {r: np.stack([fork_rollout(traffic, v, None if r == observed else r,
                                                                 future_frames, hidden_rng, which)
                                                    for _ in range(redraws)])
                                       for r in [observed, *forked]}
                alts[-1]["hidden"] = {"speed_mps": float(v.speed), "target_speed_mps": float(v.target_speed)}
    env.close()
    stated_list = [{"entry": "->".join(map(str, e)), "probabilities": {r: i["p"] for r, i in sorted(tb.items())}}
                   for e, tb in zip(spec.entries, traffic.table, strict=True)]
    return SimulationRun(rows, cars, _fill_observed(alts, rows, future_frames), stated_list)


def _fill_observed(alts: list[dict], rows: list[tuple], future_frames: int) -> list[dict]:
    """The observed route's future is the recording itself; entries whose car leaves before t0 + F are dropped."""
    state = {(r[0], r[1]): r[2:7] for r in rows}
    kept = []
    for a in alts:
        steps = [state.get((a["track_id"], a["t"] + f)) for f in range(1, future_frames + 1)]
        if any(s is None for s in steps):
            continue
        recorded = np.asarray(steps, dtype=np.float64)
        a["futures"] = {r: recorded if f is None else f for r, f in a["futures"].items()}
        kept.append(a)
    return kept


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


MAX_ROUTES = 3  # routes per car in the alternatives files (3 at the junctions, 2 on the merge)


def _write_routes(run: SimulationRun, scenario: str, spec: ScenarioSpec, folder: Path,
                  recording_frames: int) -> None:
    """Sidecar per recording: every car seen in it, its drawn route and the probabilities it was drawn from."""
    in_file: dict[int, set] = {}
    for r in run.rows:
        in_file.setdefault(r[1] // recording_frames, set()).add(r[0])
    for c, tids in sorted(in_file.items()):
        doc = {"format": ROUTES_FORMAT, "scenario": scenario, "map": spec.name, "stated": run.stated,
               "cars": {str(t): {**run.cars[t], "entry": run.stated[run.cars[t]["entry"]]["entry"]}
                        for t in sorted(tids)}}
        (folder / f"vehicle_tracks_{c:03d}_routes.json").write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")


def _write_alternatives(run: SimulationRun, folder: Path, recording_frames: int, future_frames: int) -> list[Path]:
    """`vehicle_tracks_NNN_alternatives.npz` per recording holding forked samples (format: docs/data.md)."""
    by_file: dict[int, list[dict]] = {}
    for a in run.alternatives:
        by_file.setdefault(a["t"] // recording_frames, []).append(a)
    paths = []
    for c, alts in sorted(by_file.items()):
        n, R, F = len(alts), MAX_ROUTES, future_frames
        arr = {"track_id": np.zeros(n, np.int64), "frame_id": np.zeros(n, np.int64),
               "route": np.full((n, R), "", dtype="U8"), "stated_prob": np.zeros((n, R)),
               "prob": np.zeros((n, R)), "observed": np.zeros((n, R), bool), "valid": np.zeros((n, R), bool),
               "forked": np.zeros((n, R), bool),
               "xy": np.zeros((n, R, F, 2)), "psi": np.zeros((n, R, F))}
        redraws = {len(a["redrawn"][a["observed"]]) if "redrawn" in a else 0 for a in alts}
        if len(redraws) > 1:
            raise ValueError(f"recording {c}: every forked sample needs the same number of redraws, got {redraws}")
        if (N := redraws.pop()) > 0:
            arr["redrawn_xy"] = np.zeros((n, R, N, F, 2))
        for i, a in enumerate(alts):
            arr["track_id"][i], arr["frame_id"][i] = a["track_id"], a["t"] - c * recording_frames + 1
            for j, r in enumerate(a["routes"]):
                fut = a["futures"][r]
                arr["route"][i, j], arr["stated_prob"][i, j], arr["prob"][i, j] = r, a["stated"][j], a["prob"][j]
                arr["observed"][i, j], arr["valid"][i, j] = r == a["observed"], True
                arr["forked"][i, j] = r in a["forked"]
                arr["xy"][i, j], arr["psi"][i, j] = fut[:, :2], fut[:, 4]
                if "redrawn_xy" in arr:  # a route that was not forked shares the observed route's future
                    arr["redrawn_xy"][i, j] = a["redrawn"][r if r in a["forked"] else a["observed"]][..., :2]
        path = folder / f"vehicle_tracks_{c:03d}_alternatives.npz"
        np.savez_compressed(path, **arr)
        paths.append(path)
    return paths


def scenario_seed(seed: int, k: int) -> int:
    """The generator seed of the k-th scenario of a `simulate(..., seed)` call."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1)[0])


def forked_test_recording(scenario: str, k: int, minutes: float, seed: int, recording_s: float = RECORDING_S,
                          stride: int = 10, redraws: int = 0, warmup_s: float = WARMUP_S,
                          which: tuple[str, ...] = HIDDEN) -> list[dict]:
    """The alternatives of scenario `scenario` (the k-th of a `simulate(..., seed, known_truth=True)` call, one test
    file) as that call forks them, without writing files; with `redraws`, each also carries `redrawn` (`which` of
    HIDDEN drawn again) and `hidden`."""
    rf = int(round(recording_s / DT_S))
    return _simulate_rows(SCENARIOS[scenario], 60.0 * minutes, scenario_seed(seed, k), warmup_s, scenario,
                          first_test_frame(minutes, rf, 1), rf, stride, redraws=redraws, which=which).alternatives


def first_test_frame(minutes: float, recording_frames: int, test_files: int) -> int:
    """The first frame of the last `test_files` recordings of `minutes` cut into files of `recording_frames`."""
    n_files = int(math.ceil(round(60.0 * minutes / DT_S) / recording_frames))
    return max(0, n_files - test_files) * recording_frames


def simulate(out_dir, minutes: float, seed: int, scenarios=("intersection", "roundabout", "merge"),
             recording_s: float = RECORDING_S, warmup_s: float = WARMUP_S, known_truth: bool = False,
             test_files: int = 1, stride: int = 10, history_frames: int = 10, future_frames: int = 30,
             redraws: int = 0) -> dict:
    """Simulate `minutes` of traffic per scenario and write maps, recordings and route sidecars under out_dir.

    Each scenario runs `warmup_s` unrecorded seconds first (the roads start empty), then is cut into files of
    `recording_s`. With `known_truth`, the last `test_files` recordings of each scenario also get their true
    alternatives at every t0 with frame_id % stride == 0 (the cache's grid at that stride), and with `redraws` each
    route's future also rolled out that many times with the car's hidden behaviour drawn again (`redrawn_xy`; the
    recordings and the one rollout per route do not change). Returns a summary: per scenario the files, tracks and
    rows written (and the forked samples and test files).
    """
    out_dir = Path(out_dir)
    summary: dict = {"out": str(out_dir), "seed": seed, "minutes": minutes, "scenarios": {},
                     **({"redraws": redraws} if redraws else {})}
    rf = int(round(recording_s / DT_S))
    if known_truth and (test_files < 1 or stride < 1):
        raise ValueError(f"test_files and stride must be >= 1 (got {test_files}, {stride})")
    if redraws < 0 or (redraws and not known_truth):
        raise ValueError(f"redraws must be >= 0 and needs known_truth (got {redraws}, known_truth={known_truth})")
    for k, name in enumerate(scenarios):
        if name not in SCENARIOS:
            raise ValueError(f"unknown scenario {name!r} (choose from {list(SCENARIOS)})")
        spec = SCENARIOS[name]
        sub_seed = scenario_seed(seed, k)
        alt_from = first_test_frame(minutes, rf, test_files) if known_truth else None
        run = _simulate_rows(spec, 60.0 * minutes, sub_seed, warmup_s, name, alt_from, rf, stride, history_frames,
                             future_frames, redraws=redraws)
        env, road = _make_road(spec, sub_seed)
        write_map(road, out_dir / "maps" / f"{spec.name}.osm")
        env.close()
        folder = out_dir / "train" / spec.name
        files = _write_tracks(run.rows, folder, rf)
        _write_routes(run, name, spec, folder, rf)
        entry = {"map": spec.name, "files": len(files), "rows": len(run.rows), "tracks": len({r[0] for r in run.rows})}
        if known_truth:
            alt_paths = _write_alternatives(run, folder, rf, future_frames)
            entry["test_files"] = [str(p.relative_to(out_dir)) for p in files[-test_files:]]
            entry["alternative_files"] = len(alt_paths)
            entry["forked_samples"] = len(run.alternatives)
        summary["scenarios"][name] = entry
    return summary
