"""model.trajectory.serving and TrajectoryPredictor.predict_scene: the model-side serving call, without the service.

Checks the Reconstruct metrics against hand values and scipy, the agent <-> world transforms against each other
(round trip; a translated scene gives the same modes translated), and predict_scene against the stages run
one by one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.stats import multivariate_normal

from model.bundle import load_predictor
from model.data.batch import MAP_TYPES
from model.data.features import rotation, to_agent_frame
from model.data.scene import AgentHistory, MapPolylines
from model.metrics import path_mixture_nll
from model.trajectory.bundle import make_random_bundle
from model.trajectory.serving import reconstruction_metrics, to_world_frame
from model.types import AgentFuture


def test_displacement_errors_by_hand():
    fut = np.zeros((3, 2))
    xy = np.stack([np.full((3, 2), [3.0, 4.0]), np.array([[0.0, 0], [0, 1], [0, 2]])])  # (M=2, T=3, 2)
    cov = np.broadcast_to(np.eye(2), (2, 3, 2, 2)).copy()
    mask = np.array([True, True, False])
    m = reconstruction_metrics(xy, cov, np.array([0.5, 0.5]), fut, mask)
    assert m["min_ade_m"] == 0.5 and m["min_fde_m"] == 1.0  # mode 1: errors 0, 1 on the valid steps; last valid t=1
    nan = reconstruction_metrics(xy, cov, np.array([0.5, 0.5]), fut, np.zeros(3, bool))
    assert all(math.isnan(v) for v in nan.values())


def test_path_mixture_nll_matches_scipy():
    rng = np.random.default_rng(0)
    M, T = 3, 4
    xy, fut = rng.normal(size=(M, T, 2)), rng.normal(size=(T, 2))
    a = rng.normal(size=(M, T, 2, 2))
    cov = a @ a.transpose(0, 1, 3, 2) + 0.5 * np.eye(2)
    prob = np.array([0.5, 0.3, 0.2])
    mask = np.array([True, True, False, True])
    valid = np.flatnonzero(mask)
    ref = -np.log(sum(prob[m] * np.prod([multivariate_normal(xy[m, t], cov[m, t]).pdf(fut[t]) for t in valid])
                      for m in range(M))) / len(valid)
    np.testing.assert_allclose(reconstruction_metrics(xy, cov, prob, fut, mask)["nll"], ref, rtol=1e-9)
    batched = path_mixture_nll(torch.from_numpy(xy)[None], torch.from_numpy(cov)[None], torch.from_numpy(prob)[None],
                               torch.from_numpy(fut)[None], torch.from_numpy(mask)[None])
    np.testing.assert_allclose(batched.numpy(), [ref], rtol=1e-9)


def test_to_world_frame_rotates_and_translates():
    xy = np.array([[[1.0, 0.0]]])  # one step 1 m ahead of a target facing +y
    cov = np.array([[[[4.0, 0.0], [0.0, 1.0]]]])
    xy_w, yaw_w, cov_w = to_world_frame(xy, np.array([[0.5]]), cov, np.array([10.0, 20.0]), math.pi / 2)
    np.testing.assert_allclose(xy_w, [[[10.0, 21.0]]], atol=1e-12)
    np.testing.assert_allclose(yaw_w, [[0.5 + math.pi / 2]])
    np.testing.assert_allclose(cov_w, [[[[1.0, 0.0], [0.0, 4.0]]]], atol=1e-12)


def _scene(rot: float = 0.0, shift=(0.0, 0.0)):
    """Three cars on a two-lane road (history 10 frames at 10 Hz), moved rigidly by `rot` rad and `shift` m."""
    c, s = math.cos(rot), math.sin(rot)
    R, d = np.array([[c, -s], [s, c]]), np.asarray(shift)
    t = (np.arange(10) - 9) * 0.1
    agents = []
    for i, (y0, v) in enumerate([(0.0, 8.0), (3.5, 11.0), (0.0, 6.0)]):
        x0 = [0.0, -5.0, 20.0][i]
        xy = np.stack([x0 + v * t, np.full(10, y0)], -1) @ R.T + d
        vel = np.tile(np.array([v, 0.0]) @ R.T, (10, 1))
        agents.append(AgentHistory(f"car{i}", "car", xy, np.full(10, rot), vel, np.ones(10, bool), 4.5, 1.8))
    lanes = [np.stack([np.linspace(-41.37, 63.1, 30), np.full(30, y)], -1) @ R.T + d for y in (-1.9, 1.6, 5.0)]
    futures = {}
    for a in agents:
        k = np.arange(1, 31)[:, None] * 0.1
        fut = a.xy_m[-1] + k * a.vel_mps[-1]
        futures[a.track_id] = AgentFuture(fut, np.full(30, rot), np.ones(30, bool))
    return agents, MapPolylines(lanes, [MAP_TYPES.index("solid")] * len(lanes)), futures


@pytest.fixture(scope="module")
def predictor(tmp_path_factory):
    return load_predictor(make_random_bundle(tmp_path_factory.mktemp("b") / "tiny", variant="tiny", seed=0),
                          domain="trajectory")


def test_predict_scene_world_frame_modes(predictor):
    agents, lanes, _ = _scene()
    out = predictor.predict_scene(agents, ["car0", "car2"], lanes)
    assert [m.agent_id for m in out] == ["car0", "car2"]
    T = predictor.sample_config.future_frames
    for modes in out:
        M = len(modes.prob)
        assert modes.xy_m.shape == (M, T, 2) and modes.cov_m2.shape == (M, T, 2, 2) and modes.yaw_rad.shape == (M, T)
        assert np.all(np.diff(modes.prob) <= 0) and math.isclose(float(modes.prob.sum()), 1.0, rel_tol=1e-5)
        assert modes.metrics is None
    again = predictor.predict_scene(agents, ["car0", "car2"], lanes)
    for a, b in zip(out, again, strict=True):  # deterministic, bit for bit
        assert np.array_equal(a.xy_m, b.xy_m) and np.array_equal(a.prob, b.prob)


def test_agent_and_world_frames_are_inverse():
    rng = np.random.default_rng(3)
    origin, yaw0 = rng.normal(0, 100, size=(1, 2)), rng.uniform(-math.pi, math.pi, size=1)
    xy_world = rng.normal(0, 50, size=(1, 4, 7, 2))  # (B=1, M, T, 2)
    xy_agent = to_agent_frame(xy_world, origin, rotation(yaw0))
    back, _, _ = to_world_frame(xy_agent[0], np.zeros((4, 7)), np.broadcast_to(np.eye(2), (4, 7, 2, 2)),
                                origin[0], float(yaw0[0]))
    np.testing.assert_allclose(back, xy_world[0], atol=1e-9)


def test_a_translated_scene_gives_the_same_modes_translated(predictor):
    """Positions on a 1/256 m grid and a power-of-two shift: the agent-frame samples are bit-identical, so the
    modes must be too, and the world-frame answer moves by exactly the shift."""
    shift = np.array([256.0, -64.0])

    def on_grid(agents, lanes):
        for a in agents:
            a.xy_m = np.round(a.xy_m * 256) / 256
        return agents, MapPolylines([np.round(p * 256) / 256 for p in lanes.polylines], lanes.types)

    agents, lanes = on_grid(*_scene()[:2])
    moved = [AgentHistory(a.track_id, a.agent_type, a.xy_m + shift, a.yaw_rad, a.vel_mps, a.mask, a.length_m,
                          a.width_m) for a in agents]
    moved_lanes = MapPolylines([p + shift for p in lanes.polylines], lanes.types)
    base, other = predictor.predict_scene(agents, ["car1"], lanes)[0], predictor.predict_scene(
        moved, ["car1"], moved_lanes)[0]
    assert np.array_equal(base.prob, other.prob) and np.array_equal(base.cov_m2, other.cov_m2)
    np.testing.assert_allclose(other.xy_m, base.xy_m + shift, atol=1e-9)


def test_reconstruct_scene_reports_metrics_against_the_future(predictor):
    agents, lanes, futures = _scene()
    out = predictor.predict_scene(agents, ["car0"], lanes, {"car0": futures["car0"]})
    m = out[0].metrics
    assert m is not None and set(m) == {"min_ade_m", "min_fde_m", "nll"}
    # minADE by hand in the world frame (a rigid transform keeps distances)
    ade = np.linalg.norm(out[0].xy_m - futures["car0"].xy_m[None], axis=-1).mean(-1).min()
    np.testing.assert_allclose(m["min_ade_m"], ade, rtol=1e-5)


def test_bad_scene_is_a_value_error_naming_the_target(predictor):
    agents, lanes, _ = _scene()
    with pytest.raises(ValueError, match="nobody"):
        predictor.predict_scene(agents, ["nobody"], lanes)
