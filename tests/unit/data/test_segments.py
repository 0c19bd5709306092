import numpy as np

from model.data.segments import SegmentIndex, cut_polyline


def test_cut_polyline_spacing_mask_and_end_point():
    line = np.array([[0.0, 0.0], [25.0, 0.0]])
    xy, mask = cut_polyline(line, 10.0, 11)
    assert xy.shape == (3, 11, 2) and mask[:2].all()
    assert mask[2].sum() == 6 and np.allclose(xy[2, mask[2], 0], [20, 21, 22, 23, 24, 25])
    assert np.allclose(xy[0, :, 0], np.arange(11.0))
    bent = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    xy, mask = cut_polyline(bent, 10.0, 11)
    assert xy.shape[0] == 1 and np.allclose(xy[0][mask[0]][-1], [3.0, 4.0]) and mask[0].sum() == 8
    assert cut_polyline(np.array([[1.0, 1.0], [1.0, 1.0]]), 10.0, 11)[0].shape[0] == 0


def test_query_matches_brute_force():
    rng = np.random.default_rng(0)
    polys = [np.cumsum(rng.normal(size=(rng.integers(2, 30), 2)) * 4, axis=0) + rng.uniform(-100, 100, 2)
             for _ in range(60)]
    idx = SegmentIndex.build(polys, [i % 7 for i in range(60)], 10.0, 10)
    origins = rng.uniform(-80, 80, size=(20, 2))
    for o, got in zip(origins, idx.query(origins, 30.0, 10_000), strict=True):
        d = np.where(idx.mask, np.linalg.norm(idx.xy - o, axis=-1), np.inf).min(-1)
        assert set(got.tolist()) == set(np.flatnonzero(d <= 30.0).tolist())
    capped = idx.query(origins[:1], 30.0, 3)[0]
    d = np.where(idx.mask[capped], np.linalg.norm(idx.xy[capped] - origins[0], axis=-1), np.inf).min(-1)
    assert len(capped) <= 3 and np.all(np.diff(d) >= 0)


def test_empty_map_index():
    idx = SegmentIndex.build([], [], 10.0, 10)
    assert len(idx) == 0 and [len(q) for q in idx.query(np.zeros((2, 2)), 50.0, 8)] == [0, 0]
