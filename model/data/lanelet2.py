"""Lanelet2 maps read straight from their OSM XML (no lanelet2 C++ dependency).

INTERACTION maps store fake lat/lon near (0, 0). Projecting them with UTM zone 31 (WGS84) and subtracting the
projection of the origin (0, 0) gives the local metric frame of the tracks (as the official devkit and the authors'
`extract_maps.py` do). Every way (lanelet boundaries, stop lines, crosswalks, curbs ...) becomes one polyline with a
`MAP_TYPES` id; traffic sign / light ways (poles, not road geometry) are skipped.

Bad input (no nodes, a way or lanelet that references a missing element, non-numeric coordinates, broken XML) raises
`MapError` naming the file and line.
"""

from __future__ import annotations

import gzip
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from xml.parsers import expat

import numpy as np

from model.data.batch import MAP_TYPES
from model.data.scene import MapPolylines

SKIPPED_WAY_TYPES = frozenset({"traffic_sign", "traffic_light"})
_BORDER_TYPES = frozenset({"curbstone", "road_border", "guard_rail", "fence", "wall", "keepout"})
_CROSSWALK_TYPES = frozenset({"pedestrian_marking", "zebra_marking"})


class MapError(ValueError):
    """A malformed lanelet2 map (the message names the file and line)."""


def way_type_id(tags: dict[str, str]) -> int:
    """MAP_TYPES id of a way from its OSM tags (`type`, `subtype`)."""
    wtype, subtype = tags.get("type", ""), tags.get("subtype", "")
    if wtype in ("line_thin", "line_thick"):
        dashed = "dashed" in subtype and "solid" not in subtype
        return MAP_TYPES.index("dashed" if dashed else "solid")
    if wtype == "virtual":
        return MAP_TYPES.index("virtual")
    if wtype in _BORDER_TYPES:
        return MAP_TYPES.index("road_border")
    if wtype == "stop_line":
        return MAP_TYPES.index("stop_line")
    if wtype in _CROSSWALK_TYPES:
        return MAP_TYPES.index("crosswalk")
    return MAP_TYPES.index("other")


@lru_cache(maxsize=1)
def _utm31():
    from pyproj import Transformer

    transformer = Transformer.from_crs("EPSG:4326", "+proj=utm +zone=31 +ellps=WGS84 +units=m", always_xy=True)
    e0, n0 = transformer.transform(0.0, 0.0)
    return transformer, e0, n0


def project_latlon(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """(n,) lat, lon in degrees -> (n, 2) local x, y in m (UTM zone 31 minus the projection of (0, 0))."""
    transformer, e0, n0 = _utm31()
    e, n = transformer.transform(np.asarray(lon, dtype=np.float64), np.asarray(lat, dtype=np.float64))
    return np.stack([np.asarray(e) - e0, np.asarray(n) - n0], axis=-1)


def unproject_xy(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `project_latlon`: (n, 2) local metres -> (lat, lon) in degrees."""
    transformer, e0, n0 = _utm31()
    lon, lat = transformer.transform(xy[:, 0] + e0, xy[:, 1] + n0, direction="INVERSE")
    return np.asarray(lat), np.asarray(lon)


@dataclass
class Lanelet:
    id: int
    left_way: int
    right_way: int
    subtype: str


@dataclass
class LaneletMap:
    """A parsed map: every kept way as a world-frame polyline (m) with its type, and the lanelets."""

    path: Path
    polylines: MapPolylines
    way_ids: list[int]  # OSM id of each polyline
    lanelets: list[Lanelet]
    extent: tuple[float, float, float, float]  # xmin, ymin, xmax, ymax over all nodes, m
    node_count: int
    tags: dict[int, dict[str, str]] = field(default_factory=dict)  # way id -> tags


class _Parser:
    """Streaming expat parser that keeps line numbers for error messages."""

    def __init__(self, path: Path):
        self.path = path
        self.p = expat.ParserCreate()
        self.p.StartElementHandler = self.start
        self.p.EndElementHandler = self.end
        self.node_ids: list[int] = []
        self.lat: list[float] = []
        self.lon: list[float] = []
        self.ways: dict[int, tuple[list[int], dict[str, str], int]] = {}  # id -> (node refs, tags, line)
        self.relations: list[tuple[int, list[tuple[str, str, int]], dict[str, str], int]] = []
        self._cur: tuple[str, int] | None = None
        self._refs: list = []
        self._tags: dict[str, str] = {}
        self._line = 0
        self.saw_osm = False

    def fail(self, msg: str, line: int | None = None) -> MapError:
        return MapError(f"{self.path}:{line if line is not None else self.p.CurrentLineNumber}: {msg}")

    def _int(self, attrs: dict[str, str], key: str) -> int:
        try:
            return int(attrs[key])
        except (KeyError, ValueError):
            raise self.fail(f"attribute {key!r} missing or not an integer") from None

    def start(self, name: str, attrs: dict[str, str]) -> None:
        if name == "osm":
            self.saw_osm = True
        elif name == "node":
            nid = self._int(attrs, "id")
            try:
                lat, lon = float(attrs["lat"]), float(attrs["lon"])
            except (KeyError, ValueError):
                raise self.fail(f"node {nid}: lat/lon missing or not a number") from None
            if not (np.isfinite(lat) and np.isfinite(lon)):
                raise self.fail(f"node {nid}: non-finite lat/lon")
            self.node_ids.append(nid)
            self.lat.append(lat)
            self.lon.append(lon)
        elif name in ("way", "relation"):
            self._cur = (name, self._int(attrs, "id"))
            self._refs, self._tags, self._line = [], {}, self.p.CurrentLineNumber
        elif name == "nd" and self._cur is not None:
            self._refs.append(self._int(attrs, "ref"))
        elif name == "member" and self._cur is not None:
            self._refs.append((attrs.get("type", ""), attrs.get("role", ""), self._int(attrs, "ref")))
        elif name == "tag" and self._cur is not None:
            self._tags[attrs.get("k", "")] = attrs.get("v", "")

    def end(self, name: str) -> None:
        if self._cur is None or name != self._cur[0]:
            return
        kind, eid = self._cur
        if kind == "way":
            self.ways[eid] = (self._refs, self._tags, self._line)
        else:
            self.relations.append((eid, self._refs, self._tags, self._line))
        self._cur = None

    def run(self) -> None:
        opener = gzip.open if self.path.suffix == ".gz" else open
        try:
            with opener(self.path, "rb") as fh:
                self.p.ParseFile(fh)
        except expat.ExpatError as exc:
            raise MapError(f"{self.path}:{exc.lineno}: malformed XML ({expat.errors.messages[exc.code]})") from None
        except OSError as exc:
            raise MapError(f"{self.path}: cannot read map ({exc})") from None


def read_map(path: str | Path) -> LaneletMap:
    """Parse a lanelet2 OSM file (plain or .gz) into world-frame polylines (see the module docstring)."""
    path = Path(path)
    ps = _Parser(path)
    ps.run()
    if not ps.saw_osm:
        raise MapError(f"{path}:1: not an OSM file (no <osm> element)")
    if not ps.node_ids:
        raise MapError(f"{path}: map has no nodes")
    node_xy = project_latlon(np.asarray(ps.lat), np.asarray(ps.lon))  # (n, 2) m
    index = {nid: i for i, nid in enumerate(ps.node_ids)}
    polylines: list[np.ndarray] = []
    types: list[int] = []
    way_ids: list[int] = []
    for wid, (refs, tags, line) in ps.ways.items():
        missing = [r for r in refs if r not in index]
        if missing:
            raise MapError(f"{path}:{line}: way {wid} references missing node {missing[0]}")
        if tags.get("type") in SKIPPED_WAY_TYPES or len(refs) < 2:
            continue
        polylines.append(node_xy[[index[r] for r in refs]])
        types.append(way_type_id(tags))
        way_ids.append(wid)
    lanelets = []
    for rid, members, tags, line in ps.relations:
        for mtype, role, ref in members:
            if mtype == "way" and ref not in ps.ways:
                raise MapError(f"{path}:{line}: relation {rid} ({role}) references missing way {ref}")
            if mtype == "node" and ref not in index:
                raise MapError(f"{path}:{line}: relation {rid} ({role}) references missing node {ref}")
        if tags.get("type") != "lanelet":
            continue
        roles = {role: ref for mtype, role, ref in members if mtype == "way"}
        if "left" not in roles or "right" not in roles:
            raise MapError(f"{path}:{line}: lanelet {rid} lacks a left or right way member")
        lanelets.append(Lanelet(rid, roles["left"], roles["right"], tags.get("subtype", "")))
    lo, hi = node_xy.min(axis=0), node_xy.max(axis=0)
    return LaneletMap(
        path=path,
        polylines=MapPolylines(polylines=polylines, types=types),
        way_ids=way_ids,
        lanelets=lanelets,
        extent=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
        node_count=len(ps.node_ids),
        tags={wid: ps.ways[wid][1] for wid in way_ids},
    )
