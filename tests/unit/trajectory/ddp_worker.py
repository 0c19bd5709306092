"""Run by test_ddp.py under torchrun: train `tiny` for one epoch on synthetic data, write a parameter digest."""

import hashlib
import os
import sys
from pathlib import Path

import numpy as np
import torch

from model.data.batch import SampleConfig
from model.trajectory.config import get_variant
from model.trajectory.synthetic import synthetic_batch
from model.trajectory.train import TrainOptions, train


class _DS:
    def __init__(self) -> None:
        self.b = synthetic_batch(32, torch.Generator().manual_seed(0), SampleConfig(max_neighbours=4, max_segments=4))

    def __len__(self) -> int:
        return self.b.batch_size

    def get_batch(self, idx):
        return self.b.index(torch.as_tensor(np.asarray(idx)))


def main() -> None:
    torch.set_num_threads(1)
    out = Path(sys.argv[1])
    opts = TrainOptions(epochs=1, batch_size=8, progress=False, val_samples=0, device="cpu")
    result = train(get_variant("tiny"), _DS(), None, out, opts)
    digest = hashlib.sha256()
    for _, v in result.model.named_parameters():  # BN running stats are per rank (rank 0 broadcasts them)
        digest.update(v.detach().numpy().tobytes())
    (out / f"rank{os.environ['RANK']}.txt").write_text(digest.hexdigest())


if __name__ == "__main__":
    main()
