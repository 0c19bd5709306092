"""The training fast path compiled with `torch.compile` (inductor): the same maths with fused element-wise passes.

On this CPU the training step is memory-bound in two places (benchmarks.train_speed; profile of cvae_k6_compact at
batch 128, one thread): the star-graph attention over every map segment's vectors, (S, V, d) tensors with S about
6,000, where each element-wise op and its backward is one pass over memory, and the temporal CNN of the target and
its neighbours. Compiling exactly those two dense functions (`PolylineEncoder.segment_tokens`, `TempCNN.forward_fast`)
fuses the passes; everything with data-dependent shapes (gathering the valid segments and neighbours) stays eager
around them, so the compiled graphs see one dynamic size (the rows) and compile once per module.

- Same maths: the compiled functions are the fast path's own Python functions; tests/unit/trajectory/test_compiled.py
  checks outputs and gradients against the plain modules within 1e-5.
- Cost: the first step compiles (about a minute per distinct width on two cores; inductor caches the code under
  its cache directory, so later processes reuse it). It needs a C++ compiler (`g++`), so it is an option of
  training (`cuae train --compile`), off by default, never used in serving.
"""

from __future__ import annotations

import os
import shutil

import torch
from torch import nn

from model.trajectory.blocks import TempCNN
from model.trajectory.encoder import PolylineEncoder

RECOMPILE_LIMIT = 32


def compiler_missing() -> str | None:
    """Why compiling cannot work here (a sentence), or None when a C++ compiler is found."""
    cxx = os.environ.get("CXX", "")
    if (cxx and shutil.which(cxx)) or any(shutil.which(c) for c in ("g++", "c++", "clang++")):
        return None
    return "torch.compile needs a C++ compiler (g++, c++ or clang++ on PATH, or $CXX) to build its CPU kernels"


def compile_fast_path(model: nn.Module) -> nn.Module:
    """Compile the dense functions of every temporal CNN and polyline encoder of `model` (in place).

    They take effect where the fast path is on (model.trajectory.cvae.set_fast_path); `uncompile` drops them.
    Raises RuntimeError when no C++ compiler is found.
    """
    missing = compiler_missing()
    if missing:
        raise RuntimeError(missing)
    # dynamo keeps its compiled variants per code object, and the three temporal CNNs share `forward_fast` (with
    # their own sequence lengths, each in training and in no-grad validation): room for all of them, or the later
    # ones would silently run eager
    torch._dynamo.config.recompile_limit = max(torch._dynamo.config.recompile_limit, RECOMPILE_LIMIT)
    for module in model.modules():
        if isinstance(module, TempCNN):
            module.compiled = torch.compile(module.forward_fast, dynamic=True)
        elif isinstance(module, PolylineEncoder):
            module.compiled = torch.compile(module.segment_tokens, dynamic=True)
    return model


def uncompile(model: nn.Module) -> nn.Module:
    """Back to the eager functions (in place)."""
    for module in model.modules():
        if isinstance(module, TempCNN | PolylineEncoder):
            module.compiled = None
    return model
