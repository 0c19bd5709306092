from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from model.data.batch import MAP_TYPES
from model.data.lanelet2 import MapError, project_latlon, read_map, unproject_xy, way_type_id
from tests.unit.data.conftest import MINI

MAP = MINI / "maps" / "DR_Test.osm"


def test_projection_round_trip_and_origin():
    xy = np.array([[0.0, 0.0], [1000.0, 1000.0], [1100.5, 950.25]])
    lat, lon = unproject_xy(xy)
    assert np.allclose(project_latlon(lat, lon), xy, atol=1e-6)
    assert abs(lat[0]) < 1e-12 and abs(lon[0]) < 1e-12


def test_fixture_map_polylines_types_and_extent():
    m = read_map(MAP)
    assert m.node_count == 19
    assert len(m.lanelets) == 2 and {(la.left_way, la.right_way) for la in m.lanelets} == {(102, 101), (102, 103)}
    names = {wid: MAP_TYPES[t] for wid, t in zip(m.way_ids, m.polylines.types, strict=True)}
    assert names == {101: "road_border", 102: "dashed", 103: "solid", 104: "virtual", 105: "stop_line",
                     106: "crosswalk"}  # the traffic sign way (107) is skipped
    curb = m.polylines.polylines[m.way_ids.index(101)]
    assert np.allclose(curb[:, 1], 996.5, atol=1e-5) and np.allclose(curb[[0, -1], 0], [900, 1100], atol=1e-5)
    assert np.allclose(m.extent, (900, 995, 1100, 1007), atol=1e-5)


@pytest.mark.parametrize("tags,name", [
    ({"type": "line_thin", "subtype": "solid_solid"}, "solid"), ({"type": "line_thick"}, "solid"),
    ({"type": "line_thin", "subtype": "dashed"}, "dashed"), ({"type": "guard_rail"}, "road_border"),
    ({"type": "zebra_marking"}, "crosswalk"), ({"type": "bike_marking"}, "other")])
def test_way_type_mapping(tags, name):
    assert MAP_TYPES[way_type_id(tags)] == name


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.osm"
    p.write_text(text)
    return p


@pytest.mark.parametrize("body,needle", [
    ('<osm version="0.6">\n</osm>\n', "no nodes"),
    ('<osm>\n<node id="1" lat="0" lon="0"/>\n<way id="5">\n<nd ref="1"/>\n<nd ref="2"/>\n</way>\n</osm>\n',
     "bad.osm:3: way 5 references missing node 2"),
    ('<osm>\n<node id="1" lat="0" lon="0"/>\n<relation id="9">\n<member type="way" ref="7" role="left"/>\n'
     '<tag k="type" v="lanelet"/>\n</relation>\n</osm>\n', "bad.osm:3: relation 9 (left) references missing way 7"),
    ('<osm>\n<node id="1" lat="abc" lon="0"/>\n</osm>\n', "bad.osm:2: node 1: lat/lon"),
    ('<osm>\n<node id="1" lat="0" lon="0">\n</osm>\n', "bad.osm:3: malformed XML"),
    ("<html></html>\n", "not an OSM file"),
])
def test_bad_maps_name_file_and_line(tmp_path, body, needle):
    with pytest.raises(MapError, match=needle.replace("(", r"\(").replace(")", r"\)")):
        read_map(_write(tmp_path, body))


@pytest.mark.realdata
def test_every_shared_map_parses_and_holds_its_tracks(interaction_root):
    maps = sorted((interaction_root / "maps").glob("DR_*.osm"))
    assert len(maps) == 10
    for mp in maps:
        m = read_map(mp)
        types = {MAP_TYPES[t] for t in m.polylines.types}
        assert {"solid", "road_border"} <= types, mp.name
        folder = interaction_root / "train" / mp.stem
        xmin, ymin, xmax, ymax = m.extent
        for rec_path in sorted(folder.glob("*_tracks_*.csv.gz")):
            xy = pd.read_csv(rec_path, usecols=["x", "y"]).to_numpy()  # positions only: fast over 133 files
            inside = (xy[:, 0] >= xmin - 5) & (xy[:, 0] <= xmax + 5) & (xy[:, 1] >= ymin - 5) & (xy[:, 1] <= ymax + 5)
            assert inside.mean() > 0.999, f"{rec_path}: {1 - inside.mean():.4f} of positions outside {m.extent}"
