"""Parameter initialisation from an explicit torch.Generator (no global RNG), PyTorch's default schemes.

Modules are first built (which draws from the global RNG inside PyTorch), then every parameter is overwritten here
from `generator`, so the weights depend only on the seed: Linear/Conv1d as `reset_parameters` (Kaiming-uniform
a=sqrt(5), bias U(+-1/sqrt(fan_in))), GRU U(+-1/sqrt(hidden)), attention in-projections Xavier-uniform with zero
biases, norms ones/zeros, any other parameter (GAT attention vectors) Xavier-uniform.
"""

from __future__ import annotations

import math

import torch
from torch import nn


def _linear_like(weight: torch.Tensor, bias: torch.Tensor | None, g: torch.Generator) -> None:
    nn.init.kaiming_uniform_(weight, a=math.sqrt(5), generator=g)
    if bias is not None:
        fan_in = weight[0].numel()
        bound = 1.0 / math.sqrt(fan_in) if fan_in > 0 else 0.0
        nn.init.uniform_(bias, -bound, bound, generator=g)


@torch.no_grad()
def init_parameters(model: nn.Module, generator: torch.Generator) -> nn.Module:
    """Re-initialise every parameter of `model` from `generator` (module order is deterministic)."""
    done: set[int] = set()
    for module in model.modules():
        own = [p for p in module.parameters(recurse=False)]
        if not own:
            continue
        if isinstance(module, nn.Linear | nn.Conv1d):
            _linear_like(module.weight, module.bias, generator)
        elif isinstance(module, nn.GRU):
            bound = 1.0 / math.sqrt(module.hidden_size)
            for p in own:
                nn.init.uniform_(p, -bound, bound, generator=generator)
        elif isinstance(module, nn.MultiheadAttention):
            nn.init.xavier_uniform_(module.in_proj_weight, generator=generator)
            nn.init.zeros_(module.in_proj_bias)
        elif isinstance(module, nn.LayerNorm | nn.BatchNorm1d | nn.GroupNorm):
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)
        else:
            for name, p in module.named_parameters(recurse=False):
                if "bias" in name or p.dim() < 2:
                    nn.init.zeros_(p)
                else:
                    nn.init.xavier_uniform_(p, generator=generator)
        done.update(id(p) for p in own)
    missing = [n for n, p in model.named_parameters() if id(p) not in done]
    if missing:  # pragma: no cover - every module type above owns its parameters
        raise RuntimeError(f"init_parameters: parameters not initialised: {missing[:5]}")
    return model
