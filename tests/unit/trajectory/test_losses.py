import dataclasses
import math

import numpy as np
import torch

from model.trajectory.config import LossConfig, get_variant
from model.trajectory.cvae import TrainOutputs
from model.trajectory.heads import LatentDist
from model.trajectory.losses import cluster_moments, component_moments, compute_loss, trajectory_nll


def _outputs(xy: torch.Tensor, C: int = 1, D: int = 2) -> TrainOutputs:
    B = xy.shape[0]
    zeros = torch.zeros(B, C, D)
    dist = LatentDist(zeros, zeros, torch.full((B, C), -math.log(C)))
    return TrainOutputs(dist, dist, torch.zeros(B, C, xy.shape[2], D), xy)


def test_trajectory_nll_by_hand():
    pred = torch.tensor([[[[1.0, 0.0], [0.0, 2.0]]]])  # (B=1, K=1, T=2, 2)
    gt = torch.zeros(1, 2, 2)
    mask = torch.tensor([[True, True]])
    # per axis 0.5 d^2 + 0.5 log 2 pi, four axes
    expected = 0.5 * (1 + 4) + 4 * 0.5 * math.log(2 * math.pi)
    assert math.isclose(float(trajectory_nll(pred, gt, 1.0, mask)), expected, rel_tol=1e-6)
    masked = trajectory_nll(pred, gt, 1.0, torch.tensor([[True, False]]))
    assert math.isclose(float(masked), 0.5 + 2 * 0.5 * math.log(2 * math.pi), rel_tol=1e-6)
    # std 2: d^2 / 8 + log 2 + 0.5 log 2 pi per axis
    s2 = trajectory_nll(pred, gt, 2.0, mask)
    assert math.isclose(float(s2), 5 / 8 + 4 * (math.log(2) + 0.5 * math.log(2 * math.pi)), rel_tol=1e-6)


def test_rec_samples_vs_rec_dist_by_hand():
    T = 30
    xy = torch.zeros(1, 1, 2, T, 2)
    xy[0, 0, 0, :, 0] = 1.0  # two samples at +1 and -1 m: the mean is exact, each sample is 1 m off
    xy[0, 0, 1, :, 0] = -1.0
    gt, mask = torch.zeros(1, T, 2), torch.ones(1, T, dtype=torch.bool)
    const = 2 * T * 0.5 * math.log(2 * math.pi)
    _, samples = compute_loss(get_variant("cvae_k6"), _outputs(xy), gt, mask)
    _, dist = compute_loss(get_variant("cuae_k6"), _outputs(xy), gt, mask)
    assert math.isclose(samples["rec"], 0.5 * T + const, rel_tol=1e-5)
    assert math.isclose(dist["rec"], const, rel_tol=1e-5)
    assert samples["kl"] == 0.0


def test_cluster_moments_match_numpy(gen):
    xy = torch.randn(2, 9, 4, 2, generator=gen)
    labels = torch.tensor([[0, 0, 1, 1, 1, 2, 0, 1, 2], [0, 1, 1, 1, 1, 1, 1, 1, 1]])
    mean, std, counts = cluster_moments(xy, labels, 3)
    a = xy.numpy()
    for b in range(2):
        for m in range(3):
            sel = labels[b].numpy() == m
            assert counts[b, m] == sel.sum()
            if sel.sum() == 0:
                continue
            assert np.allclose(mean[b, m].numpy(), a[b, sel].mean(0), atol=1e-6)
            if sel.sum() > 1:
                assert np.allclose(std[b, m].numpy(), a[b, sel].std(0, ddof=1), atol=1e-5)


def test_cluster_wta_loss_is_the_best_cluster_and_mean_is_the_average():
    T = 30
    xy = torch.zeros(1, 1, 12, T, 2)
    xy[0, 0, :6, :, 0] = 0.05 * torch.arange(6.0)[:, None]  # a cluster near the ground truth
    xy[0, 0, 6:, :, 0] = 10.0 + 0.05 * torch.arange(6.0)[:, None]  # a far cluster
    gt, mask = torch.zeros(1, T, 2), torch.ones(1, T, dtype=torch.bool)
    cfg = get_variant("cuae_clusters")
    cfg = cfg.replace(inference=cfg.inference.__class__(method="clusters", num_modes=2))
    _, wta = compute_loss(cfg, _outputs(xy), gt, mask)
    _, mean = compute_loss(cfg.replace(loss=cfg.loss.__class__(rec="clusters_mean")), _outputs(xy), gt, mask)
    near = trajectory_nll(xy[0, 0, :6].mean(0)[None], gt, 0.1, mask)  # std clamps at 0.1
    assert math.isclose(wta["rec"], float(near), rel_tol=1e-4)
    assert mean["rec"] > 100 * wta["rec"]


def test_gmm_loss_terms_by_hand():
    T, C, K = 30, 2, 4
    xy = torch.zeros(1, C, K, T, 2)
    xy[0, 1] += 5.0  # component 1 is 5 m off in x and y; component 0 is exact with zero spread
    gt, mask = torch.zeros(1, T, 2), torch.ones(1, T, dtype=torch.bool)
    base = get_variant("gmm_cuae")
    paper = LossConfig()  # the paper's GMM loss (the GMM rows train with the authors': see the variants test)
    cfg = base.replace(loss=dataclasses.replace(base.loss, gmm_component_kl=paper.gmm_component_kl,
                                                gmm_weight_kl_detach=paper.gmm_weight_kl_detach,
                                                gmm_onehot_kl=paper.gmm_onehot_kl))
    out = _outputs(xy, C=C)
    _, logs = compute_loss(cfg, out, gt, mask)
    var = cfg.loss.gmm_min_var_m2  # the winner (component 0) has covariance var * I and zero error
    nll = math.log(2 * math.pi) + math.log(var)
    assert math.isclose(logs["nll_winner"], nll, rel_tol=1e-5)
    w = np.array([0.5, 0.5])
    target = np.array([1 - 1e-6 + 1e-6 / 2, 1e-6 / 2])
    kl_onehot = float((w * np.log(w / target)).sum())
    assert math.isclose(logs["kl_onehot"], kl_onehot, rel_tol=1e-4)
    assert math.isclose(logs["rec"], cfg.loss.rec_weight * nll + kl_onehot, rel_tol=1e-4)
    assert logs["kl"] == 0.0  # identical posterior and prior


def test_component_moments_population_covariance():
    xy = torch.tensor([[[[[1.0, 0.0]], [[-1.0, 0.0]]]]])  # (1, 1, 2, 1, 2)
    c, cov = component_moments(xy, 0.0)
    assert torch.allclose(c, torch.zeros(1, 1, 1, 2))
    assert torch.allclose(cov[0, 0, 0], torch.tensor([[1.0, 0.0], [0.0, 0.0]]))


def test_kl_term_matches_torch_distributions(gen):
    mu_q, lv_q, mu_p, lv_p = (torch.randn(3, 1, 4, generator=gen) for _ in range(4))
    xy = torch.zeros(3, 1, 6, 30, 2)
    out = TrainOutputs(LatentDist(mu_q, lv_q, torch.zeros(3, 1)), LatentDist(mu_p, lv_p, torch.zeros(3, 1)),
                       torch.zeros(3, 1, 6, 4), xy)
    _, logs = compute_loss(get_variant("cvae_k6"), out, torch.zeros(3, 30, 2), torch.ones(3, 30, dtype=torch.bool))
    q = torch.distributions.Normal(mu_q, torch.exp(0.5 * lv_q))
    p = torch.distributions.Normal(mu_p, torch.exp(0.5 * lv_p))
    ref = torch.distributions.kl_divergence(q, p).sum(-1).mean()
    assert math.isclose(logs["kl_raw"], float(ref), rel_tol=1e-5)


def test_cluster_wta_gradient_by_hand():
    """WTA cluster REC: gradient only to the winner's members, (centroid - gt) / (n sigma^2) with the clamped std.

    Labels carry no gradient; a singleton (std 0) gives finite gradients; a cluster wider than the clamp also
    gets the gradient through its std (d/dx of d^2/(2 s^2) + log s with s the unbiased member std).
    """
    T = 30
    cfg = get_variant("cuae_clusters")
    cfg = cfg.replace(inference=cfg.inference.__class__(method="clusters", num_modes=2))
    gt, mask = torch.zeros(1, T, 2), torch.ones(1, T, dtype=torch.bool)
    tight = torch.zeros(1, 1, 4, T, 2)
    tight[0, 0, :3, :, 0] = 1.0 + 0.01 * torch.arange(3.0)[:, None]  # std 0.01 m < clamp 0.1 m
    tight[0, 0, 3, :, 0] = 20.0  # a singleton far away
    tight.requires_grad_(True)
    loss, _ = compute_loss(cfg, _outputs(tight), gt, mask)
    loss.backward()
    g = tight.grad[0, 0]
    centroid_x = 1.01
    assert torch.allclose(g[:3, :, 0], torch.full((3, T), centroid_x / (3 * 0.1**2)), rtol=1e-4)
    assert torch.all(g[:3, :, 1] == 0) and torch.all(g[3] == 0)

    wide = torch.zeros(1, 1, 4, T, 2)
    wide[0, 0, :3, :, 0] = torch.tensor([0.0, 1.0, 2.0])[:, None]  # std 1 m
    wide[0, 0, :3, :, 1] = 0.5
    wide[0, 0, 3] = 50.0
    wide.requires_grad_(True)
    loss, _ = compute_loss(cfg, _outputs(wide), gt, mask)
    loss.backward()
    ref = wide.detach()[0, 0, :3].clone().requires_grad_(True)
    s = ref.std(0, unbiased=True).clamp(0.1, 10.0)
    nll = (0.5 * (ref.mean(0) / s) ** 2 + torch.log(s) + 0.5 * math.log(2 * math.pi)).sum()
    nll.backward()
    assert torch.allclose(wide.grad[0, 0, :3], ref.grad, rtol=1e-4, atol=1e-6)
    assert torch.all(wide.grad[0, 0, 3] == 0)
    assert torch.isfinite(wide.grad).all()


def _gmm_case(post_logw=None, prior_logw=None):
    """Two components, component 0 exact (the winner); posterior means 0 and (1, 0), prior means 0, unit variances:
    KL(post_0 || prior_0) = 0, KL(post_1 || prior_1) = 0.5."""
    T, C, K, D = 30, 2, 4, 2
    xy = torch.zeros(1, C, K, T, 2)
    xy[0, 1] += 5.0
    mu = torch.zeros(1, C, D)
    mu[0, 1, 0] = 1.0
    lw_q = torch.log(torch.tensor([[0.5, 0.5]])) if post_logw is None else post_logw
    lw_p = torch.log(torch.tensor([[0.8, 0.2]])) if prior_logw is None else prior_logw
    post = LatentDist(mu, torch.zeros(1, C, D), lw_q)
    prior = LatentDist(torch.zeros(1, C, D), torch.zeros(1, C, D), lw_p)
    out = TrainOutputs(post, prior, torch.zeros(1, C, K, D), xy)
    return out, torch.zeros(1, T, 2), torch.ones(1, T, dtype=torch.bool)


def test_gmm_loss_variants_by_hand():
    """issue 9, 3.6: component KL over all components or the winner only; the one-hot term's direction or none."""
    from dataclasses import replace

    from model.trajectory.losses import gmm_losses

    base = get_variant("gmm_cuae")
    w, wp = np.array([0.5, 0.5]), np.array([0.8, 0.2])
    kl_w = float((w * np.log(w / wp)).sum())
    target = np.array([1 - 1e-6 + 1e-6 / 2, 1e-6 / 2])
    expected_onehot = {
        "weights_to_onehot": float((w * np.log(w / target)).sum()),
        "onehot_to_weights": float((target * np.log(target / w)).sum()) / 2,
        "none": 0.0,
    }
    for comp, kl_c in (("all", 0.5), ("winner", 0.0)):
        for kind, onehot in expected_onehot.items():
            cfg = base.replace(loss=replace(base.loss, gmm_component_kl=comp, gmm_onehot_kl=kind))
            out, gt, mask = _gmm_case()
            terms = gmm_losses(cfg, out, gt, mask)
            assert math.isclose(float(terms["kl"]), cfg.loss.beta * kl_c + kl_w, rel_tol=1e-5), (comp, kind)
            assert math.isclose(float(terms["kl_onehot"]), onehot, rel_tol=1e-4, abs_tol=1e-9), (comp, kind)
            nll = float(terms["nll_winner"])
            assert math.isclose(float(terms["rec"]), cfg.loss.rec_weight * nll + onehot, rel_tol=1e-4)
    # the authors' term is about -(1/C) log w_winner = log(2) / 2 here; today's default is about 6.6 nats
    assert abs(expected_onehot["onehot_to_weights"] - math.log(2) / 2) < 1e-4
    bad = base.replace(loss=replace(base.loss, gmm_onehot_kl="reverse"))
    out, gt, mask = _gmm_case()
    try:
        gmm_losses(bad, out, gt, mask)
        raise AssertionError("an unknown gmm_onehot_kl must raise")
    except ValueError as exc:
        assert "gmm_onehot_kl" in str(exc)


def test_gmm_weight_kl_detach_stops_the_posterior_weight_gradient():
    from dataclasses import replace

    from model.trajectory.losses import gmm_losses

    base = get_variant("gmm_cuae")
    # the GMM rows use the authors' loss, chosen by benchmarks.gmm_loss; LossConfig's defaults stay the paper's
    assert (base.loss.gmm_component_kl, base.loss.gmm_weight_kl_detach, base.loss.gmm_onehot_kl) == (
        "winner", True, "onehot_to_weights")
    paper = LossConfig()
    assert (paper.gmm_component_kl, paper.gmm_weight_kl_detach, paper.gmm_onehot_kl) == (
        "all", False, "weights_to_onehot")
    for detach in (False, True):
        cfg = base.replace(loss=replace(base.loss, gmm_weight_kl_detach=detach, gmm_component_kl="winner"))
        lw_q = torch.log(torch.tensor([[0.5, 0.5]])).requires_grad_(True)
        lw_p = torch.log(torch.tensor([[0.8, 0.2]])).requires_grad_(True)
        out, gt, mask = _gmm_case(lw_q, lw_p)
        g_q, g_p = torch.autograd.grad(gmm_losses(cfg, out, gt, mask)["kl"].sum(), [lw_q, lw_p], allow_unused=True)
        assert g_p is not None and float(g_p.abs().sum()) > 0  # the prior weights always learn
        if detach:
            assert g_q is None or float(g_q.abs().sum()) == 0.0
        else:
            assert float(g_q.abs().sum()) > 0
