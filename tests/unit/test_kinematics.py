import numpy as np
import torch

from model.kinematics import inverse_actions, rollout


def test_zero_control_keeps_speed_and_heading():
    xy, yaw, speed = rollout(torch.zeros(3, 30, 2), torch.tensor([0.0, 5.0, 10.0]), torch.tensor([4.0, 4.0, 4.0]))
    assert torch.allclose(speed, torch.tensor([0.0, 5.0, 10.0])[:, None].expand(3, 30))
    assert torch.allclose(yaw, torch.zeros(3, 30))
    assert torch.allclose(xy[:, -1, 0], torch.tensor([0.0, 15.0, 30.0]), atol=1e-4)


def test_inverse_then_rollout_reproduces_a_curved_track():
    t = np.arange(31) * 0.1
    radius, omega = 20.0, 0.4
    xy = np.stack([radius * np.sin(omega * t), radius * (1 - np.cos(omega * t))], -1)[None]
    actions = inverse_actions(xy, np.zeros(1), np.array([radius * omega]), np.array([4.5]))
    out, _, _ = rollout(torch.from_numpy(actions).double(), torch.tensor([radius * omega]).double(),
                        torch.tensor([4.5]).double())
    err = np.linalg.norm(out.numpy() - xy[:, 1:], axis=-1)
    assert err.max() < 0.02
