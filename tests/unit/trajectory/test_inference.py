import dataclasses

import pytest
import torch

from model.trajectory.bundle import init_model
from model.trajectory.config import get_variant
from model.trajectory.inference import per_sample_normal, predict_modes, sample_seeds
from model.trajectory.predictor import TrajectoryPredictor
from model.trajectory.synthetic import synthetic_batch

from .conftest import SMALL


def _predictor(name: str, mixture=None) -> TrajectoryPredictor:
    return TrajectoryPredictor(init_model(get_variant(name), 0), mixture)


@pytest.mark.parametrize("name", ["tiny", "tiny_cvae", "tiny_gmm"])
def test_modes_are_valid_and_deterministic(name, batch):
    pred = _predictor(name)
    a, b = pred.predict(batch), pred.predict(batch)
    M = pred.info["num_modes"]
    assert a.xy.shape == (6, M, 30, 2) and a.cov.shape == (6, M, 30, 2, 2) and a.yaw.shape == (6, M, 30)
    assert torch.allclose(a.prob.sum(-1), torch.ones(6), atol=1e-6) and bool((a.prob >= 0).all())
    assert bool((torch.linalg.eigvalsh(a.cov) > 0).all())
    for field in ("xy", "yaw", "cov", "prob"):
        assert torch.equal(getattr(a, field), getattr(b, field))


@pytest.mark.parametrize("name", ["tiny", "tiny_cvae", "tiny_gmm"])
def test_a_target_alone_or_in_a_batch_agrees(name, batch):
    pred = _predictor(name)
    full = pred.predict(batch)
    for i in (0, 4):
        alone = pred.predict(batch.index([i]))
        assert (full.xy[i] - alone.xy[0]).abs().max() < 1e-5
        assert torch.allclose(full.prob[i], alone.prob[0], atol=1e-6)
    reordered = pred.predict(batch.index([5, 2]))
    assert (full.xy[[5, 2]] - reordered.xy).abs().max() < 1e-5


def test_padding_does_not_change_predictions():
    from model.data.batch import SampleConfig

    small = synthetic_batch(3, torch.Generator().manual_seed(4), SMALL)
    big = synthetic_batch(3, torch.Generator().manual_seed(4), SampleConfig(max_neighbours=20, max_segments=30))
    pred = _predictor("tiny")
    assert (pred.predict(small).xy - pred.predict(big).xy).abs().max() < 1e-5


def test_per_sample_seeds_depend_on_the_sample_only(batch):
    seeds = sample_seeds(batch)
    assert len(set(seeds)) == 6
    assert sample_seeds(batch.index([3]))[0] == seeds[3]
    noise = per_sample_normal(seeds, (2, 3), torch.zeros(1))
    assert torch.equal(noise[3], per_sample_normal([seeds[3]], (2, 3), torch.zeros(1))[0])


def test_reconstruct_uses_the_posterior_and_needs_the_future(batch):
    pred = _predictor("tiny")
    rec = pred.reconstruct(batch)
    assert rec.xy.shape == (6, 6, 30, 2)
    assert not torch.allclose(rec.xy, pred.predict(batch).xy)
    no_future = dataclasses.replace(batch, fut_mask=torch.zeros_like(batch.fut_mask))
    with pytest.raises(ValueError, match="ground-truth future"):
        pred.reconstruct(no_future)


def test_cxp_inference_with_a_fitted_mixture(batch):
    from model.expost import EMConfig, fit_gmm
    from model.trajectory.inference import latent_pairs

    model = init_model(get_variant("tiny_cxp"), 0).eval()
    pairs = latent_pairs(model, batch, torch.Generator().manual_seed(0))
    assert pairs.shape == (6 * 17, 16)
    gmm = fit_gmm(pairs.double(), EMConfig(n_components=3, max_iter=5), torch.Generator().manual_seed(0))
    pred = TrajectoryPredictor(model, gmm)
    out = pred.predict(batch)
    assert out.method == "cxp+clusters" and out.xy.shape == (6, 6, 30, 2)
    assert torch.equal(out.xy, pred.predict(batch).xy)
    assert (out.xy[2] - pred.predict(batch.index([2])).xy[0]).abs().max() < 1e-5
    with pytest.raises(ValueError, match="mixture"):
        predict_modes(model, batch, None)


def test_info_fields():
    info = _predictor("tiny").info
    assert info["latent_method"] == "sigma" and info["inference"] == "clusters" and info["num_modes"] == 6
    assert set(info) >= {"name", "variant", "version", "bundle_hash", "latent_dim", "device"}


def test_history_length_mismatch_is_refused():
    from model.data.batch import SampleConfig

    b = synthetic_batch(2, torch.Generator().manual_seed(0), SampleConfig(history_frames=8, max_neighbours=4,
                                                                           max_segments=4))
    with pytest.raises(ValueError, match="history_frames=10"):
        _predictor("tiny").predict(b)


def _cuae_k6(train: str, infer: str):
    """A tiny CUAE K=6 (pairs without the mean) with the given training / inference sigma selections."""
    base = get_variant("tiny")
    sampling = dataclasses.replace(base.sampling, num_samples=6, train_heuristic=train, infer_heuristic=infer)
    cfg = base.replace(name="tiny_k6", sampling=sampling, loss=dataclasses.replace(base.loss, rec="dist"),
                       inference=dataclasses.replace(base.inference, method="raw", num_modes=6))
    return init_model(cfg, 0).eval()


def test_sigma_selection_is_a_config_choice_and_deterministic_per_sample(batch):
    """issue 9, 3.4: the inference selection may follow the training rule (the authors' random pairs, seeded per
    sample) or be the top-variance pairs; either way a sample's points depend on that sample alone."""
    from model.trajectory.inference import infer_latents

    rand, top = _cuae_k6("random_pairs", "random_pairs"), _cuae_k6("random_pairs", "top_variance_pairs")
    top.load_state_dict(rand.state_dict())
    dist = rand.prior(rand.condition(batch))
    seeds = sample_seeds(batch)
    z_rand = infer_latents(rand.cfg, dist, seeds)[:, 0]  # (B, 6, D)
    z_top = infer_latents(top.cfg, dist, seeds)[:, 0]
    D = dist.mu.shape[-1]

    def axes(z):  # the axis index of each +/- pair (one nonzero offset per point)
        return (z - dist.mu[:, 0, None]).abs().argmax(-1)

    std = dist.std[:, 0]
    assert torch.equal(axes(z_top)[:, :3], std.topk(3, -1).indices)  # the three largest-variance axes
    a = axes(z_rand)
    assert torch.equal(a[:, :3], a[:, 3:])  # pairs on one axis, + then -
    assert len({tuple(r.tolist()) for r in a[:, :3]}) > 1  # a random choice, not the same axes for every sample
    assert int((a[:, :3] < D).all()) == 1
    again = infer_latents(rand.cfg, rand.prior(rand.condition(batch.index([4, 1]))), sample_seeds(batch.index([4, 1])))
    assert torch.allclose(again[:, 0], z_rand[[4, 1]], atol=1e-6)  # alone / reordered: the same points
    p1, p2 = predict_modes(rand, batch), predict_modes(rand, batch)
    assert torch.equal(p1.xy, p2.xy)
    assert not torch.allclose(p1.xy, predict_modes(top, batch).xy)


def test_cxp_component_modes_are_the_decoded_sigma_means_of_the_conditional(batch):
    """issue 9, 3.2: the conditional mixture as C modes (weights w_c|z, component-mean sigma trajectories)."""
    from model.expost import EMConfig, fit_gmm
    from model.sampling import sigma_points
    from model.trajectory.evaluate import cxp_mixture_nll
    from model.trajectory.inference import _cxp_conditional, cast_batch, cxp_component_modes, latent_pairs

    model = init_model(get_variant("tiny_cxp"), 0).eval().double()
    b64 = cast_batch(batch, torch.float64)
    pairs = latent_pairs(model, b64, torch.Generator().manual_seed(0))
    gmm = fit_gmm(pairs.double(), EMConfig(n_components=3, max_iter=5), torch.Generator().manual_seed(0))
    modes = cxp_component_modes(model, batch, gmm, components_per_chunk=2)
    assert modes.xy.shape == (6, 3, 30, 2) and modes.cov.shape == (6, 3, 30, 2, 2)
    again = cxp_component_modes(model, batch, gmm, components_per_chunk=3)
    assert torch.equal(modes.xy, again.xy) and torch.equal(modes.prob, again.prob)  # deterministic, chunk-free
    with torch.no_grad():
        cond = model.condition(b64)
        conditional = _cxp_conditional(model.cfg, model.prior(cond), gmm, sample_seeds(b64))
        assert torch.allclose(modes.prob, conditional.log_weights.exp(), atol=1e-9)
        pts = sigma_points(conditional.means[:, 1], conditional.scale_tril[:, 1])  # component 1, (B, 2D+1, D)
        xy, _ = model.decode(cond, pts, b64)
    assert (modes.xy[:, 1] - xy.mean(1)).abs().max() < 1e-5
    std = xy.std(1).clamp(*model.cfg.loss.std_clamp_m)
    assert (modes.cov[:, 1, :, 0, 0] - std[..., 0] ** 2).abs().max() < 1e-5
    nll = cxp_mixture_nll(modes, batch)
    assert set(nll) == {f"nll_cxp_{k}_{h}" for k in ("mix", "avg") for h in ("1s", "2s", "3s")}
    assert bool((nll["nll_cxp_mix_3s"] <= nll["nll_cxp_avg_3s"] + 1e-5).all())  # Jensen: -log E <= E -log
    pred = TrajectoryPredictor(model, gmm)
    assert pred.cxp_components(batch).xy.shape == (6, 3, 30, 2)
    assert _predictor("tiny").cxp_components(batch) is None


def test_gmm_sigma_selection_can_follow_the_training_rule(batch):
    """GMM-CUAE: mean + random pairs per component at inference too, the same for a sample alone or in a batch."""
    base = get_variant("tiny_gmm")
    sampling = dataclasses.replace(base.sampling, num_samples=9, train_heuristic="mean_random_pairs",
                                   infer_heuristic="mean_random_pairs")
    pred = TrajectoryPredictor(init_model(base.replace(name="tiny_gmm_rp", sampling=sampling), 0))
    full, again = pred.predict(batch), pred.predict(batch)
    assert torch.equal(full.xy, again.xy) and full.xy.shape == (6, 3, 30, 2)
    alone = pred.predict(batch.index([2]))
    assert (full.xy[2] - alone.xy[0]).abs().max() < 1e-5


def _float32_predictor(name: str) -> TrajectoryPredictor:
    return TrajectoryPredictor(init_model(get_variant(name), 0), precision="float32")


@pytest.mark.parametrize("name", ["tiny", "tiny_cvae", "tiny_gmm", "cuae_clusters", "cuae_k6_compact"])
def test_float32_serving_is_bitwise_batch_invariant(name, batch):
    """The float32 serving path (fast modules, row-padded products): a target gets bit-identical modes alone, in
    any sub-batch and in any order."""
    pred = _float32_predictor(name)
    full = pred.predict(batch)
    for idx in ([0], [4], [5, 2], [1, 2, 3]):
        part = pred.predict(batch.index(idx))
        for field in ("xy", "yaw", "cov", "prob"):
            assert torch.equal(getattr(part, field), getattr(full, field)[idx]), (name, idx, field)


@pytest.mark.parametrize("name", ["tiny", "tiny_cvae", "tiny_gmm"])
def test_float32_and_float64_serving_agree(name, batch):
    """Same weights, same latents (seeds hash float64 values whatever the precision): decodes differ by float32
    rounding only."""
    a, b = _predictor(name).predict(batch), _float32_predictor(name).predict(batch)
    assert (a.xy - b.xy).abs().max() < 1e-4
    torch.testing.assert_close(a.prob, b.prob, atol=1e-6, rtol=0)
    assert _float32_predictor(name).info["precision"] == "float32"


def test_float32_serving_runs_no_product_with_few_rows(batch):
    """Every 2-D product of the float32 forward of one target has at least MIN_ROWS rows (a new layer that skips
    model.row_invariant shows up here before it breaks batch invariance)."""
    from torch.utils._python_dispatch import TorchDispatchMode

    from model.row_invariant import MIN_ROWS

    aten = torch.ops.aten
    few: list[tuple] = []

    class Probe(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            if func in (aten.mm.default, aten.addmm.default):
                a = args[0] if func is aten.mm.default else args[1]
                if a.shape[0] < MIN_ROWS:
                    few.append((str(func), tuple(a.shape)))
            if func in (aten.mv.default, aten.addmv.default, aten.convolution.default):
                few.append((str(func),))
            return func(*args, **(kwargs or {}))

    for name in ("tiny", "tiny_gmm", "cuae_k6"):
        pred = _float32_predictor(name)
        with Probe():
            pred.predict(batch.index([0]))
            pred.reconstruct(batch.index([0]))
    assert few == []


def test_the_inference_sigma_spread_places_the_prior_points_and_zero_keeps_the_training_one(batch):
    """`inference.sigma_spread` s puts the decoded prior sigma points at mean +- s std (0: sqrt(D + sampling lambda),
    the paper's sqrt(D)); it changes the modes, not the training."""
    from model.trajectory.inference import infer_latents

    model = init_model(get_variant("tiny"), 0)  # sigma sampling, K = 2D + 1
    with torch.no_grad():
        dist = model.prior(model.condition(batch))
    seeds = sample_seeds(batch)
    cfg = model.cfg
    D = cfg.latent.dim

    def offsets(spread: float) -> torch.Tensor:
        c = cfg.replace(inference=dataclasses.replace(cfg.inference, sigma_spread=spread))
        z = infer_latents(c, dist, seeds)[:, 0]  # (B, K, D)
        return ((z - dist.mu[:, 0, None]) / dist.std[:, 0, None]).abs().amax(-1)  # per point, in stds

    paper = offsets(0.0)
    assert torch.allclose(paper.amax(-1), torch.full_like(paper[:, 0], D ** 0.5), rtol=1e-5)
    assert torch.allclose(offsets(D ** 0.5), paper, rtol=1e-5, atol=1e-6)  # s = sqrt(D): the paper's points
    wide = offsets(7.0)
    assert torch.allclose(wide.amax(-1), torch.full_like(wide[:, 0], 7.0), rtol=1e-5)
    assert float(wide.amin()) == pytest.approx(0.0, abs=1e-5)  # the mean point stays
    before = predict_modes(model, batch)
    model.cfg = cfg.replace(inference=dataclasses.replace(cfg.inference, sigma_spread=7.0))
    assert not torch.allclose(predict_modes(model, batch).xy, before.xy)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), True, "2"])
def test_a_bad_sigma_spread_is_refused(bad):
    from model.trajectory.config import InferenceConfig

    with pytest.raises(ValueError, match="sigma_spread"):
        InferenceConfig(sigma_spread=bad)
