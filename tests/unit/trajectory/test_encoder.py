import dataclasses

import torch

from model.data.batch import TrajectoryBatch
from model.trajectory.config import EncoderConfig
from model.trajectory.encoder import ContextEncoder, StarGAT, history_channels
from model.trajectory.init import init_parameters

CFG = EncoderConfig(d_model=16, heads=2, gat_heads=2, cnn_widths=(8, 16, 16))


def _pad(batch: TrajectoryBatch, extra_n: int, extra_p: int, fill: float) -> TrajectoryBatch:
    """Add padded neighbours/segments whose (masked) values are garbage."""
    d = {f.name: getattr(batch, f.name) for f in dataclasses.fields(batch) if f.name != "meta"}
    B, N, H, _ = d["neigh_xy"].shape
    P, L = d["map_xy"].shape[1:3]

    def cat(name, shape, value, dtype=None):
        d[name] = torch.cat([d[name], torch.full(shape, value, dtype=dtype or d[name].dtype)], 1)

    cat("neigh_xy", (B, extra_n, H, 2), fill)
    cat("neigh_yaw", (B, extra_n, H), fill)
    cat("neigh_vel", (B, extra_n, H, 2), fill)
    cat("neigh_size", (B, extra_n, 2), fill)
    cat("neigh_type", (B, extra_n), 0)
    cat("neigh_mask", (B, extra_n, H), False)
    cat("map_xy", (B, extra_p, L, 2), fill)
    cat("map_type", (B, extra_p), 3)
    cat("map_mask", (B, extra_p, L), False)
    return TrajectoryBatch(**d, meta=batch.meta)


def test_shapes(batch):
    enc = ContextEncoder(CFG).eval()
    ctx, act = enc(batch)
    assert ctx.shape == (6, 16) and act.shape == (6, 16)
    assert enc.encode_future(batch).shape == (6, 16)


def test_padding_neighbours_and_polylines_does_not_change_the_output(batch):
    enc = ContextEncoder(CFG).eval()
    with torch.no_grad():
        ctx, act = enc(batch)
        ctx2, act2 = enc(_pad(batch, 5, 7, 123.0))
    assert torch.allclose(ctx, ctx2, atol=1e-5)
    assert torch.equal(act, act2)


def test_masked_values_are_ignored(batch):
    enc = ContextEncoder(CFG).eval()
    b2 = dataclasses.replace(batch)
    b2.neigh_xy = batch.neigh_xy.clone()
    b2.neigh_xy[~batch.neigh_mask] = 1e3  # absent frames of present neighbours
    b2.map_xy = batch.map_xy.clone()
    b2.map_xy[~batch.map_mask] = -1e3
    with torch.no_grad():
        assert torch.allclose(enc(batch)[0], enc(b2)[0], atol=1e-5)


def test_neighbours_and_map_change_the_context(batch):
    enc = ContextEncoder(CFG).eval()
    b2 = dataclasses.replace(batch)
    b2.neigh_xy = batch.neigh_xy + 3.0
    with torch.no_grad():
        assert not torch.allclose(enc(batch)[0], enc(b2)[0], atol=1e-4)


def test_history_channels_zero_absent_frames():
    xy = torch.ones(2, 4, 2)
    mask = torch.tensor([[True, False, True, True], [True, True, True, True]])
    ch = history_channels(xy, mask)
    assert ch.shape == (2, 4, 3)
    assert torch.equal(ch[0, 1], torch.zeros(3))
    assert torch.equal(ch[1, 1], torch.ones(3))


def test_star_gat_centre_ignores_masked_outer_nodes():
    g = torch.Generator().manual_seed(1)
    gat = init_parameters(StarGAT(4, 3, 2), g)
    centre, outer = torch.randn(1, 4, generator=g), torch.randn(1, 5, 4, generator=g)
    mask = torch.tensor([[True, True, False, True, False]])
    c1, o1 = gat(centre, outer, mask)
    outer2 = outer.clone()
    outer2[0, ~mask[0]] = 50.0
    c2, o2 = gat(centre, outer2, mask)
    assert c1.shape == (1, 6) and o1.shape == (1, 5, 6)
    assert torch.allclose(c1, c2) and torch.allclose(o1[mask], o2[mask])


def test_star_gat_matches_a_hand_computed_single_head():
    g = torch.Generator().manual_seed(0)
    gat = init_parameters(StarGAT(2, 2, 1, concat=True), g)
    centre, outer = torch.randn(1, 2, generator=g), torch.randn(1, 2, 2, generator=g)
    c, _ = gat(centre, outer, torch.ones(1, 2, dtype=torch.bool))
    W, a_s, a_d = gat.lin.weight, gat.att_src[0], gat.att_dst[0]
    h = torch.cat([centre, outer[0]]) @ W.T  # nodes: centre, outer0, outer1
    e = torch.nn.functional.leaky_relu((h[0] @ a_d) + h @ a_s, 0.2)
    expected = (e.softmax(0)[:, None] * h).sum(0) + gat.bias
    assert torch.allclose(c[0], expected, atol=1e-6)
