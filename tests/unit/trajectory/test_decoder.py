import torch

from model.kinematics import MAX_ACCEL_MPS2, MAX_STEER_RAD, rollout
from model.trajectory.config import DecoderConfig
from model.trajectory.decoder import ActionDecoder, VelocityDecoder

CFG = DecoderConfig(hidden=(16, 16), gru_hidden=8, gru_layers=1, gru_loops=2)


def test_action_decoder_unrolls_bounded_actions_with_the_bicycle_model(gen):
    dec = ActionDecoder(5, CFG, 30, 0.1).eval()
    x = 10 * torch.randn(7, 5, generator=gen)
    speed, length = 5 * torch.rand(7, generator=gen), 4 + torch.rand(7, generator=gen)
    actions = dec.trunk(x) * dec.scale
    assert actions[..., 0].abs().max() <= MAX_ACCEL_MPS2 and actions[..., 1].abs().max() <= MAX_STEER_RAD
    out = dec(x, speed, length)
    xy, yaw, _ = rollout(actions, speed, length, 0.1)
    assert out.xy.shape == (7, 30, 2) and out.yaw.shape == (7, 30)
    assert torch.allclose(out.xy, xy) and torch.allclose(out.yaw, yaw)


def test_velocity_decoder_integrates_its_velocities(gen):
    dec = VelocityDecoder(5, CFG, 30, 0.1).eval()
    x = torch.randn(3, 5, generator=gen)
    out = dec(x, torch.zeros(3), torch.ones(3))
    vel = dec.trunk(x) * CFG.max_speed_mps
    assert torch.allclose(out.xy[:, 0], vel[:, 0] * 0.1, atol=1e-6)
    assert torch.allclose(out.xy[:, 1:] - out.xy[:, :-1], vel[:, 1:] * 0.1, atol=1e-5)
