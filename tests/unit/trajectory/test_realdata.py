"""The prediction path on a real INTERACTION scene: build_samples (as the service does) -> a bundle -> modes."""

import numpy as np
import pytest
import torch

from model.data.batch import TrajectoryBatch


@pytest.mark.realdata
def test_real_scene_predicts_finite_batch_independent_modes(interaction_root, tmp_path):
    from model.data.interaction import read_recording, scene_at
    from model.data.lanelet2 import read_map
    from model.data.scene import build_samples
    from model.trajectory.bundle import load_bundle, make_random_bundle

    files = sorted((interaction_root / "train").glob("*/vehicle_tracks_*.csv*"), key=lambda p: p.stat().st_size)
    rec = read_recording(files[0])
    predictor = load_bundle(make_random_bundle(tmp_path / "b"))
    cfg = predictor.sample_config
    frame = int(np.median(rec.first_frame)) + cfg.history_frames
    agents = scene_at(rec, frame, cfg)
    targets = [a.track_id for a in agents if a.mask[-1] and a.agent_type == "car"][:4]
    assert targets, f"{files[0]}: no car at frame {frame}"
    polylines = read_map(interaction_root / "maps" / f"{rec.scenario}.osm").polylines
    batch = TrajectoryBatch.from_numpy(build_samples(agents, targets, polylines, cfg))
    out = predictor.predict(batch)
    assert out.xy.shape == (len(targets), 6, cfg.future_frames, 2)
    assert bool(torch.isfinite(out.xy).all()) and bool(torch.isfinite(out.cov).all())
    alone = predictor.predict(batch.index([len(targets) - 1]))
    assert (out.xy[-1] - alone.xy[0]).abs().max() < 1e-5
