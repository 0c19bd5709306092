"""StarNet-style context encoder (paper section "Implementation"; reference-implementation.md section 6.2).

Three token kinds, all `d_model` wide:
- the target: a temporal CNN over its history (exists, x, y) in its own t0 frame;
- map segments: each segment's point-to-point vectors (x1, y1, x2, y2, type one-hot) form a star graph around the
  target feature; two graph-attention layers (GAT, the centre and every vector attend to their neighbours plus
  themselves) and a max-pool over all nodes give one token per segment;
- neighbours: the same temporal CNN as the target over their (exists, x, y).
One pre-norm multi-head attention block (shared LayerNorm, as the authors) runs over [target, segments, neighbours]
with a key padding mask; the target token is the context. Padded neighbours and segments never enter any
computation (they are gathered out before the CNN / GAT and masked in the attention), so adding padding does not
change the output.

A second temporal CNN encodes the target's past actions (acceleration, steering); the posterior additionally
encodes the ground-truth future actions with a third one (the authors encode actions, not waypoints).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import nn

from model.data.batch import NUM_MAP_TYPES, TrajectoryBatch
from model.row_invariant import linear_rows, matmul_rows
from model.trajectory.blocks import TempCNN
from model.trajectory.config import EncoderConfig


class StarGAT(nn.Module):
    """One GAT layer (GATConv semantics, self-loops added) on star graphs: a centre node and V outer nodes."""

    def __init__(self, d_in: int, d_head: int, heads: int, concat: bool = True) -> None:
        super().__init__()
        self.heads, self.d_head, self.concat = heads, d_head, concat
        self.lin = nn.Linear(d_in, heads * d_head, bias=False)
        self.att_src = nn.Parameter(torch.empty(heads, d_head))
        self.att_dst = nn.Parameter(torch.empty(heads, d_head))
        self.bias = nn.Parameter(torch.zeros(heads * d_head if concat else d_head))
        nn.init.xavier_uniform_(self.att_src)
        nn.init.xavier_uniform_(self.att_dst)
        self.out_dim = heads * d_head if concat else d_head
        self.fast = False  # True: attention logits from folded weights, aggregation by einsum (same maths)
        # True (model.row_invariant.make_row_invariant, serving): the aggregation as an element-wise sum, since the
        # einsum's batched product of 1-row slices picks its kernel by the number of slices (the batch)
        self.row_invariant = False

    def _merge(self, h: torch.Tensor) -> torch.Tensor:  # (..., heads, d_head) -> (..., out_dim)
        return (h.flatten(-2) if self.concat else h.mean(-2)) + self.bias

    def forward(
        self, centre: torch.Tensor, outer: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """centre (S, d_in), outer (S, V, d_in), mask (S, V) -> centre (S, out), outer (S, V, out)."""
        if self.fast:
            return self.forward_fast(centre, outer, mask)
        return self.forward_reference(centre, outer, mask)

    def forward_fast(
        self, centre: torch.Tensor, outer: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The reference's maths without (S, V, heads, d_head) products for the logits and the centre's sum.

        The logit vectors are folded into the projection (a^T (W x) = (a^T W) x), so the source/destination scores
        are one small matmul each; the centre's weighted sum over its 1 + V neighbours is a batched matmul.
        """
        S, V, d_in = outer.shape
        h, dh = self.heads, self.d_head
        w = self.lin.weight.view(h, dh, d_in)
        w_scores = torch.cat([torch.einsum("hdi,hd->hi", w, self.att_src), torch.einsum("hdi,hd->hi", w, self.att_dst)])
        hc = self.lin(centre).view(S, h, dh)
        ho = self.lin(outer).view(S, V, h, dh)
        c_src, c_dst = matmul_rows(centre, w_scores.t()).split(h, -1)  # (S, h) each
        o_src, o_dst = matmul_rows(outer, w_scores.t()).split(h, -1)  # (S, V, h) each
        e_outer = F.leaky_relu(torch.stack([o_dst + o_src, o_dst + c_src[:, None]], -1), 0.2)  # (S, V, h, 2)
        a_outer = e_outer.softmax(-1)
        new_outer = a_outer[..., 0:1] * ho + a_outer[..., 1:2] * hc[:, None]  # (S, V, h, dh)
        e_self = F.leaky_relu(c_dst + c_src, 0.2)[:, None]  # (S, 1, h)
        e_out = F.leaky_relu(c_dst[:, None] + o_src, 0.2).masked_fill(~mask[..., None], float("-inf"))  # (S, V, h)
        a_centre = torch.cat([e_self, e_out], 1).softmax(1)  # (S, 1+V, h)
        if self.row_invariant:
            neighbours = (a_centre[:, 1:, :, None] * ho).sum(1)  # (S, h, dh)
        else:
            neighbours = torch.einsum("svh,svhd->shd", a_centre[:, 1:], ho)
        new_centre = a_centre[:, 0, :, None] * hc + neighbours  # (S, h, dh)
        return self._merge(new_centre), self._merge(new_outer)

    def forward_reference(
        self, centre: torch.Tensor, outer: torch.Tensor, mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        S, V, _ = outer.shape
        hc = self.lin(centre).view(S, self.heads, self.d_head)  # (S, h, dh)
        ho = self.lin(outer).view(S, V, self.heads, self.d_head)  # (S, V, h, dh)
        c_src, c_dst = (hc * self.att_src).sum(-1), (hc * self.att_dst).sum(-1)  # (S, h)
        o_src, o_dst = (ho * self.att_src).sum(-1), (ho * self.att_dst).sum(-1)  # (S, V, h)
        # outer node: attends to itself and to the centre
        e_outer = F.leaky_relu(torch.stack([o_dst + o_src, o_dst + c_src[:, None]], -1), 0.2)  # (S, V, h, 2)
        a_outer = e_outer.softmax(-1)
        new_outer = a_outer[..., 0:1] * ho + a_outer[..., 1:2] * hc[:, None]  # (S, V, h, dh)
        # centre: attends to itself and to every valid outer node
        e_self = F.leaky_relu(c_dst + c_src, 0.2)[:, None]  # (S, 1, h)
        e_out = F.leaky_relu(c_dst[:, None] + o_src, 0.2).masked_fill(~mask[..., None], float("-inf"))  # (S, V, h)
        a_centre = torch.cat([e_self, e_out], 1).softmax(1)  # (S, 1+V, h)
        new_centre = (a_centre[..., None] * torch.cat([hc[:, None], ho], 1)).sum(1)  # (S, h, dh)
        return self._merge(new_centre), self._merge(new_outer)


class PolylineEncoder(nn.Module):
    """Segment tokens from star graphs of point-to-point vectors around the target feature."""

    def __init__(self, d_model: int, gat_heads: int) -> None:
        super().__init__()
        self.vector_in = nn.Sequential(nn.Linear(4 + NUM_MAP_TYPES, d_model), nn.LayerNorm(d_model), nn.ReLU())
        d_head = max(1, d_model // (2 * gat_heads))
        self.gat1 = StarGAT(d_model, d_head, gat_heads, concat=True)
        self.norm1 = nn.LayerNorm(self.gat1.out_dim)
        self.gat2 = StarGAT(self.gat1.out_dim, d_model, 1, concat=False)
        self.norm2 = nn.LayerNorm(d_model)
        self.d_model = d_model
        self.fast = False  # True: the arg-max pool (see _masked_max)
        # True (model.row_invariant.make_row_invariant, serving): ELU through float64, whose last bits round away;
        # a float32 ELU computes a tensor's last elements (fewer than two SIMD vectors) by a scalar formula that
        # differs in the last bit, and which rows are last depends on the batch
        self.row_invariant = False
        # the fast path's `segment_tokens` compiled (model.trajectory.compiled.compile_fast_path); None: eager
        self.compiled: Callable[..., torch.Tensor] | None = None

    def forward(
        self, target: torch.Tensor, map_xy: torch.Tensor, map_type: torch.Tensor, map_mask: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """target (B, d), map_xy (B, P, L, 2), map_type (B, P), map_mask (B, P, L) -> tokens (B, P, d), valid (B, P)."""
        B, P, L, _ = map_xy.shape
        vec_mask = map_mask[:, :, 1:] & map_mask[:, :, :-1]  # (B, P, L-1)
        valid = vec_mask.any(-1)  # (B, P)
        tokens = target.new_zeros(B, P, self.d_model)
        if not bool(valid.any()):
            return tokens, valid
        b_idx, p_idx = valid.nonzero(as_tuple=True)  # S valid segments
        xy = map_xy[b_idx, p_idx]  # (S, L, 2)
        vmask = vec_mask[b_idx, p_idx]  # (S, L-1)
        onehot = F.one_hot(map_type[b_idx, p_idx].clamp(0, NUM_MAP_TYPES - 1), NUM_MAP_TYPES).to(xy.dtype)
        feats = torch.cat([xy[:, :-1], xy[:, 1:], onehot[:, None].expand(-1, L - 1, -1)], -1)  # (S, L-1, 11)
        feats = feats * vmask[..., None]
        segment = self.compiled if (self.fast and self.compiled is not None) else self.segment_tokens
        return tokens.index_put((b_idx, p_idx), segment(feats, target[b_idx], vmask)), valid

    def segment_tokens(self, feats: torch.Tensor, centre: torch.Tensor, vmask: torch.Tensor) -> torch.Tensor:
        """The dense part: vector features (S, V, 11), centre (S, d), vector mask (S, V) -> segment tokens (S, d).

        Only S varies between batches (no data-dependent shapes inside), which is what lets training compile it
        (model.trajectory.compiled)."""
        outer = self.vector_in(feats)  # (S, V, d)
        elu = _elu_float64 if self.row_invariant else F.elu
        centre, outer = self.gat1(centre, outer, vmask)
        centre, outer = elu(self.norm1(centre)), elu(self.norm1(outer))
        centre, outer = self.gat2(centre, outer, vmask)
        centre, outer = elu(self.norm2(centre)), elu(self.norm2(outer))
        pooled = _masked_max(outer, vmask, self.fast)  # (S, d)
        return torch.maximum(pooled, centre)


def _elu_float64(x: torch.Tensor) -> torch.Tensor:
    return F.elu(x.double()).to(x.dtype)


def _masked_max(x: torch.Tensor, mask: torch.Tensor, fast: bool) -> torch.Tensor:
    """Max over the node axis of x (S, V, d) where mask (S, V) holds; every row has a valid node.

    The fast path uses `max` (its backward scatters through the arg-max indices) instead of `amax` (whose backward
    compares every element with the maximum): the same values, and the same gradient except at exact ties.
    """
    filled = x.masked_fill(~mask[..., None], float("-inf"))
    return filled.max(1).values if fast else filled.amax(1)


class InteractionBlock(nn.Module):
    """Pre-norm MHA block with one shared LayerNorm: x += MHA(LN(x)); x += Linear(LN(x))."""

    def __init__(self, d_model: int, heads: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.attn = nn.MultiheadAttention(d_model, heads, batch_first=True)
        self.lin = nn.Linear(d_model, d_model)
        # True (model.row_invariant.make_row_invariant, serving): the attention written out with row-padded
        # projections, so a target's answer does not depend on its batch
        self.row_invariant = False

    def forward(self, tokens: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """tokens (B, S, d), valid (B, S) with valid[:, 0] True -> the first token after the block (B, d)."""
        x = self.norm(tokens)
        query = x[:, :1]  # only the target token is read out; the others are keys/values only
        if self.row_invariant:
            attended = self._attend(query, x, valid)
        else:
            attended, _ = self.attn(query, x, x, key_padding_mask=~valid, need_weights=False)
        out = tokens[:, :1] + attended  # (B, 1, d)
        out = out + self.lin(self.norm(out))
        return out[:, 0]

    def _attend(self, query: torch.Tensor, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """nn.MultiheadAttention's maths for query (B, 1, d) over x (B, S, d) -> (B, 1, d), with the projections
        as row-padded products (model.row_invariant) and the one query's scores and sum as element-wise products and
        sums (a batched product of 1-row slices gave last-bit differences between batch sizes)."""
        attn = self.attn
        B, S, d = x.shape
        h = attn.num_heads
        dh = d // h
        w_q, w_k, w_v = attn.in_proj_weight.chunk(3)
        b_q, b_k, b_v = attn.in_proj_bias.chunk(3)
        q = linear_rows(query, w_q, b_q).view(B, h, 1, dh)  # (B, h, 1, dh)
        k = linear_rows(x, w_k, b_k).view(B, S, h, dh).transpose(1, 2)  # (B, h, S, dh)
        v = linear_rows(x, w_v, b_v).view(B, S, h, dh).transpose(1, 2)
        scores = ((q * dh**-0.5) * k).sum(-1)  # (B, h, S); element-wise, not a product whose kernel follows B
        weights = scores.masked_fill(~valid[:, None, :], float("-inf")).softmax(-1)
        out = (weights[..., None] * v).sum(2).reshape(B, 1, d)  # (B, 1, d)
        return linear_rows(out, attn.out_proj.weight, attn.out_proj.bias)


def history_channels(xy: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """(..., H, 2), (..., H) -> (..., H, 3) channels (exists, x, y) with absent frames zeroed."""
    m = mask.to(xy.dtype)[..., None]
    return torch.cat([m, xy * m], -1)


class ContextEncoder(nn.Module):
    """Batch -> (context (B, d), past-action feature (B, d)); `encode_future` gives the GT feature (B, d)."""

    def __init__(self, cfg: EncoderConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.cfg = cfg
        self.waypoints = TempCNN(3, cfg.cnn_widths, d)
        self.past_actions = TempCNN(2, cfg.cnn_widths, d)
        self.future_actions = TempCNN(2, cfg.cnn_widths, d)
        self.polylines = PolylineEncoder(d, cfg.gat_heads)
        self.interaction = InteractionBlock(d, cfg.heads)
        self.d_model = d

    def _history_tokens(self, batch: TrajectoryBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The waypoint CNN over the target's and the valid neighbours' histories in one call.

        -> target (B, d), neighbour tokens (B, N, d) (zeros where padded), neighbour validity (B, N).
        """
        B, N, H, _ = batch.neigh_xy.shape
        valid = batch.neigh_mask.sum(-1) >= self.cfg.min_neighbour_frames  # (B, N)
        target_seq = history_channels(batch.hist_xy, batch.hist_mask)  # (B, H, 3)
        tokens = batch.neigh_xy.new_zeros(B, N, self.d_model)
        if not (self.cfg.use_neighbours and bool(valid.any())):
            return self.waypoints(target_seq), tokens, torch.zeros_like(valid)
        b_idx, n_idx = valid.nonzero(as_tuple=True)
        neigh_seq = history_channels(batch.neigh_xy[b_idx, n_idx], batch.neigh_mask[b_idx, n_idx])  # (S, H, 3)
        feats = self.waypoints(torch.cat([target_seq, neigh_seq]))  # (B + S, d): one call, per-row maths
        return feats[:B], tokens.index_put((b_idx, n_idx), feats[B:]), valid

    def forward(self, batch: TrajectoryBatch) -> tuple[torch.Tensor, torch.Tensor]:
        target, neigh, neigh_valid = self._history_tokens(batch)
        act_mask = (batch.hist_mask[:, 1:] & batch.hist_mask[:, :-1]).to(batch.hist_actions.dtype)[..., None]
        actions = self.past_actions(batch.hist_actions * act_mask)  # (B, d)
        B = target.shape[0]
        groups = [target[:, None]]
        valids = [torch.ones(B, 1, dtype=torch.bool, device=target.device)]
        if self.cfg.use_map:
            seg, seg_valid = self.polylines(target, batch.map_xy, batch.map_type, batch.map_mask)
            groups.append(seg)
            valids.append(seg_valid)
        groups.append(neigh)
        valids.append(neigh_valid)
        context = self.interaction(torch.cat(groups, 1), torch.cat(valids, 1))  # (B, d)
        return context, actions

    def encode_future(self, batch: TrajectoryBatch) -> torch.Tensor:
        """GT future actions (B, F, 2) -> (B, d); unknown steps (fut_mask False) are zeroed."""
        m = batch.fut_mask.to(batch.fut_actions.dtype)[..., None]
        return self.future_actions(batch.fut_actions * m)
