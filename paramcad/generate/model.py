"""The denoiser eps_theta(x_t, t, c): a latent (Perceiver-style) point network.

Paper section II.A.2 (eps_theta(x_t, t)) and II.C.1 (the conditional embedding
h_c and Formula 7). Per step, with N points and M latent tokens:

1. per-point features z_i = MLP(x_i) + time embedding            (N x W)
2. condition tokens [h_c, category, labels]                         (3 x 128)
   h_c = two-layer MLP([c * mask, mask]) in R^128 (paper: "projected through
   a two-layer fully connected network"), c normalised by NORMALISATION
3. Formula 7: z_i <- z_i + Attention(z_i, condition tokens), 4 heads x 32
4. M latents cross-attend to the points (read)                      (M x N)
5. latent blocks: self-attention over [latents; condition tokens] + MLP,
   adaptive LayerNorm on the timestep                              (M x M)
6. points cross-attend back to the latents (write) + per-point MLP  (N x M)
6'. optional local blocks (``local_blocks``, v2): EdgeConv over the k
   nearest noisy points, max-pooled, residual, zero-initialised    (N x k)
7. Formula 7 again, then a per-point head -> eps_i in R^3

No attention runs over point pairs, so the latent path's cost is linear in N (the paper
sizes N = 2048; dependencies.md measured full point self-attention at 538
ms/step against 16 ms for a latent design). Every per-point operation is
shared across points and every reduction over points is a softmax-weighted
sum, so the network is permutation-equivariant: permuting the input points
permutes the output rows and changes nothing else.

Formula 7 uses the points as queries and the condition tokens as keys and
values (the residual z_i + Attention(z_i, h_c) needs one output per point;
the paper's prose, which names the condition as the query, would give one
output per condition instead). With only 3 condition tokens the projections
are folded into the tokens: scores z_i . (W_q^T k_j) and values W_o v_j are
formed once per token, which is the same function as standard multi-head
attention at a fraction of the per-point cost (checked against
``torch.nn.functional.scaled_dot_product_attention`` in the tests).

Coordinates: the model works in "model space" = millimetres / ``coord_scale_mm``
(one global scale, not per shape).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import nn

from paramcad.errors import PointCloudError, SpecError
from paramcad.generate.conditioning import N_LABELS, N_PARAMS, NO_CATEGORY, Condition

__all__ = ["DenoiserConfig", "Denoiser", "ConditionAttention", "LocalBlock", "knn_indices", "timestep_embedding", "count_parameters"]


@dataclass(frozen=True)
class DenoiserConfig:
    """Architecture of ``Denoiser``; the defaults (the shipped v1) give 1.75 M parameters, 1.80 M
    with ``local_blocks=2`` (v2).

    width : per-point feature width W (112: ~11 ms/step at 2,048 points on one
        CPU thread, where 128 measured ~15 ms; see tests/test_generate_model.py).
    latent_width, n_latents, latent_layers, latent_heads : the latent stack.
    point_mlp_ratio : hidden width of the per-point MLP, in units of W.
    latent_mlp_ratio : hidden width of the latent MLPs, in units of latent_width.
    cond_dim : width of h_c and the other condition tokens (paper: 128).
    cond_hidden : hidden width of the two-layer MLP that gives h_c.
    cond_heads, cond_head_dim : Formula 7's attention (paper: 4 heads x 32).
    time_dim : sinusoidal timestep embedding width.
    num_train_timesteps : range of t the embedding expects (for validation).
    coord_scale_mm : model-space unit in mm (x_model = x_mm / coord_scale_mm).
    local_blocks : k-NN edge blocks (``LocalBlock``) after the latent write; 0 = none,
        the v1 architecture of the shipped model (v2, fine-tuned with 2, was not
        better overall: docs/generate.md). A config without the key reads as 0.
    local_k : neighbours per point (the point itself included), model-space distance.
    local_width : hidden width of the edge MLP.
    local_rel_scale : relative positions x_j - x_i enter the edge MLP multiplied by
        this (model units; 20 = 5 mm units at coord_scale_mm 100, the noise left at t ~ 20).
    """

    width: int = 112
    latent_width: int = 128
    n_latents: int = 64
    latent_layers: int = 4
    latent_heads: int = 4
    point_mlp_ratio: float = 1.0
    latent_mlp_ratio: float = 4.0
    cond_dim: int = 128
    cond_hidden: int = 128
    cond_heads: int = 4
    cond_head_dim: int = 32
    time_dim: int = 128
    num_train_timesteps: int = 1000
    coord_scale_mm: float = 100.0
    local_blocks: int = 0
    local_k: int = 16
    local_width: int = 64
    local_rel_scale: float = 20.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.type in ("int", int):
                if isinstance(v, bool) or not isinstance(v, int) or v < (0 if f.name == "local_blocks" else 1):
                    raise SpecError(f"DenoiserConfig.{f.name} must be a positive int, got {v!r}")
            else:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                    raise SpecError(f"DenoiserConfig.{f.name} must be a positive number, got {v!r}")
        if self.latent_width % self.latent_heads:
            raise SpecError(
                f"DenoiserConfig.latent_width ({self.latent_width}) must be divisible by "
                f"latent_heads ({self.latent_heads})"
            )
        if self.time_dim % 2:
            raise SpecError(f"DenoiserConfig.time_dim must be even, got {self.time_dim}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DenoiserConfig":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise SpecError(f"unknown DenoiserConfig field(s) {sorted(unknown)}")
        d = dict(d)
        if "local_blocks" not in d:  # a v1 config (written before the local block existed)
            d["local_blocks"] = 0
        return cls(**d)

    @classmethod
    def from_json(cls, text: str) -> "DenoiserConfig":
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise SpecError(f"DenoiserConfig JSON is malformed: {e}") from e
        if not isinstance(d, dict):
            raise SpecError(f"DenoiserConfig JSON must be an object, got {type(d).__name__}")
        return cls.from_dict(d)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """(B,) timesteps -> (B, dim) sinusoidal embedding [cos | sin] (Vaswani et al. 2017)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = t.to(torch.float32)[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class _MLP(nn.Sequential):
    def __init__(self, d_in: int, d_hidden: int, d_out: int) -> None:
        super().__init__(nn.Linear(d_in, d_hidden), nn.SiLU(), nn.Linear(d_hidden, d_out))


class ConditionAttention(nn.Module):
    """Formula 7: z_i' = z_i + Attention(LN(z_i), tokens), scaled dot-product, H heads x D.

    queries : (B, N, width) point features; tokens : (B, K, cond_dim).
    Computed as standard multi-head attention (q = W_q z + b_q, k = W_k c,
    v = W_v c, softmax(q k^T / sqrt(D)) v, then W_o) with the projections
    folded into the K tokens, because K (3) is much smaller than N.
    """

    def __init__(self, width: int, cond_dim: int, heads: int, head_dim: int) -> None:
        super().__init__()
        self.heads, self.head_dim = heads, head_dim
        inner = heads * head_dim
        self.norm = nn.LayerNorm(width)
        self.q = nn.Linear(width, inner)
        self.kv = nn.Linear(cond_dim, 2 * inner)
        self.out = nn.Linear(inner, width)

    def attention(self, z: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        """Attention(LN(z), tokens) without the residual: (B, N, width)."""
        B, K, _ = tokens.shape
        H, D = self.heads, self.head_dim
        h = self.norm(z)
        k, v = self.kv(tokens).view(B, K, 2, H, D).unbind(dim=2)  # (B, K, H, D) each
        wq = self.q.weight.view(H, D, -1)  # (H, D, width)
        scale = 1.0 / math.sqrt(D)
        # scores_{b,n,h,k} = (W_q h + b_q)_h . k_{h,k} / sqrt(D) = h . (W_q,h^T k) + b_q,h . k
        kq = torch.einsum("bkhd,hdw->bhkw", k, wq).reshape(B, H * K, -1) * scale
        kb = torch.einsum("bkhd,hd->bhk", k, self.q.bias.view(H, D)).reshape(B, 1, H * K) * scale
        # scores laid out (B, H, K, N): softmax over K, vectorised along N (a softmax
        # over a last dimension of size 3 is ~40x slower on CPU).
        kb = kb.transpose(1, 2)  # (B, H*K, 1)
        scores = torch.baddbmm(kb, kq, h.transpose(1, 2)).view(B, H, K, -1)
        attn = scores.softmax(dim=2).view(B, H * K, -1).transpose(1, 2)  # (B, N, H*K)
        # output = sum_h sum_k a_{h,k} W_o,h v_{h,k} + b_o
        wo = self.out.weight.view(-1, H, D)  # (width, H, D)
        vo = torch.einsum("bkhd,whd->bhkw", v, wo).reshape(B, H * K, -1)
        return torch.baddbmm(self.out.bias.view(1, 1, -1), attn, vo)

    def forward(self, z: torch.Tensor, tokens: torch.Tensor) -> torch.Tensor:
        return z + self.attention(z, tokens)


class _CrossAttention(nn.Module):
    """Pre-LN multi-head cross-attention q <- kv (no residual)."""

    def __init__(self, d_q: int, d_kv: int, d_inner: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.norm_q = nn.LayerNorm(d_q)
        self.norm_kv = nn.LayerNorm(d_kv)
        self.q = nn.Linear(d_q, d_inner)
        self.kv = nn.Linear(d_kv, 2 * d_inner)
        self.out = nn.Linear(d_inner, d_q)

    def forward(self, xq: torch.Tensor, xkv: torch.Tensor) -> torch.Tensor:
        B, Nq, _ = xq.shape
        Nk = xkv.shape[1]
        H = self.heads
        q = self.q(self.norm_q(xq)).view(B, Nq, H, -1).transpose(1, 2)
        kv = self.kv(self.norm_kv(xkv)).view(B, Nk, 2, H, -1)
        k, v = kv[:, :, 0].transpose(1, 2), kv[:, :, 1].transpose(1, 2)
        o = F.scaled_dot_product_attention(q, k, v)
        return self.out(o.transpose(1, 2).reshape(B, Nq, -1))


class _LatentBlock(nn.Module):
    """Latent self-attention over [latents; condition tokens] + MLP, adaLN-Zero on the timestep."""

    def __init__(self, d: int, heads: int, mlp_ratio: float, time_dim: int) -> None:
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(d, elementwise_affine=False)
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)
        self.norm2 = nn.LayerNorm(d, elementwise_affine=False)
        self.mlp = _MLP(d, int(round(d * mlp_ratio)), d)
        self.ada = nn.Linear(time_dim, 6 * d)
        nn.init.zeros_(self.ada.weight)
        nn.init.zeros_(self.ada.bias)

    def forward(self, lat: torch.Tensor, ctx: torch.Tensor, temb: torch.Tensor) -> torch.Tensor:
        B, M, D = lat.shape
        H = self.heads
        s1, g1, b1, s2, g2, b2 = self.ada(temb)[:, None].chunk(6, dim=-1)
        h = self.norm1(torch.cat([lat, ctx], dim=1)) * (1 + s1) + b1
        q, k, v = self.qkv(h).view(B, -1, 3, H, D // H).unbind(dim=2)
        o = F.scaled_dot_product_attention(q[:, :M].transpose(1, 2), k.transpose(1, 2), v.transpose(1, 2))
        lat = lat + g1 * self.proj(o.transpose(1, 2).reshape(B, M, D))
        return lat + g2 * self.mlp(self.norm2(lat) * (1 + s2) + b2)


def knn_indices(x: torch.Tensor, k: int, chunk: int = 1024, group: int = 16) -> torch.Tensor:
    """(B, N, 3) -> (B, N, min(k, N)) long: each point's k nearest points (itself included), exact.

    Distances by ``torch.cdist``, in query chunks of ``chunk`` rows (memory
    B x chunk x N). A plain ``topk`` over all N columns is most of the cost on a
    CPU (~19 ms at N = 2,048, one thread), so the columns are split into
    ``group``-sized groups (column j in group j mod N/group): the k groups with
    the smallest minimum hold the k nearest points (any point closer than the
    k-th group minimum lies in a group whose minimum is smaller still), so a
    ``topk`` over those k * group candidates gives exactly the k nearest
    (up to ties between equal distances). No gradient flows through the indices.
    """
    B, N, _ = x.shape
    k = min(int(k), N)
    xq = xd = x.detach()
    ng = -(-N // group)
    grouped = ng >= 2 * k
    if grouped and ng * group != N:  # pad with far-away points, never among the k nearest (k <= N)
        far = xd.abs().amax() * 4 + 1e3
        xd = torch.cat([xd, far.expand(B, ng * group - N, 3)], dim=1)
    out = []
    for s in range(0, N, chunk):
        d = torch.cdist(xq[:, s:s + chunk], xd)  # (B, n, N')
        if not grouped:
            out.append(d.topk(k, dim=-1, largest=False, sorted=True).indices)
            continue
        n = d.shape[1]
        dg = d.view(B, n, group, ng)  # column r * ng + c -> (r, c)
        gsel = dg.amin(dim=2).topk(k, dim=-1, largest=False, sorted=False).indices  # (B, n, k) groups c
        cand = torch.gather(dg, 3, gsel[:, :, None].expand(-1, -1, group, -1)).reshape(B, n, group * k)
        sel = cand.topk(k, dim=-1, largest=False, sorted=True).indices  # sel = r * k + (position in gsel)
        out.append(torch.div(sel, k, rounding_mode="floor") * ng + torch.gather(gsel, 2, sel % k))
    return torch.cat(out, dim=1) if len(out) > 1 else out[0]


class LocalBlock(nn.Module):
    """EdgeConv block (Wang et al. 2019) over a k-NN graph, residual, zero-initialised.

    z : (B, N, W) point features, h = LN(z); x : (B, N, 3) model-space points;
    idx : (B, N, k) neighbour indices (``knn_indices``). The edge function is
    one EdgeConv layer, e_ij = LeakyReLU(W1 h_j + W2' h_i + P s (x_j - x_i)),
    max-pooled over the neighbours j, then a per-point MLP back to W:

        z_i <- z_i + W_out SiLU(W_mid max_j e_ij + b)

    The first layer is applied per point (EdgeConv's trick: V_j = W1 h_j + P s x_j,
    U_i = W2' h_i - P s x_i, e_ij = LeakyReLU(V_j + U_i)), and because LeakyReLU
    is increasing, max_j LeakyReLU(V_j + U_i) = LeakyReLU(max_j V_j + U_i): the
    per-edge cost is one gather and a max (a per-edge linear layer measured
    ~25 ms a step at 2,048 points x 16 neighbours on one CPU thread, twice
    the rest of the network). W_out starts at zero, so a model with fresh
    local blocks computes exactly the function of the same model without them.
    """

    def __init__(self, width: int, hidden: int, rel_scale: float) -> None:
        super().__init__()
        self.rel_scale = float(rel_scale)
        self.norm = nn.LayerNorm(width)
        self.nbr = nn.Linear(width, hidden)  # W1 (neighbour term)
        self.ctr = nn.Linear(width, hidden, bias=False)  # W2' = W2 - W1 (centre term)
        self.pos = nn.Linear(3, hidden, bias=False)  # P (relative position)
        self.mid = nn.Linear(hidden, hidden)
        self.out = nn.Linear(hidden, width)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def edge_features(self, z: torch.Tensor, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """(B, N, hidden): max_j LeakyReLU(e_ij) computed the cheap way (see the class docstring)."""
        B, N, k = idx.shape
        h = self.norm(z)
        px = self.pos(x * self.rel_scale)
        v = self.nbr(h) + px
        u = self.ctr(h) - px
        C = v.shape[-1]
        flat = (idx + torch.arange(B, device=idx.device).view(B, 1, 1) * N).view(B * N, k)
        vf = v.reshape(B * N, C)
        if not (torch.is_grad_enabled() and v.requires_grad):
            # running maximum over the k neighbour columns: ~4x faster on a CPU than gather-then-amax
            cols = flat.t().contiguous()
            vmax = vf.index_select(0, cols[0])
            for j in range(1, k):
                torch.maximum(vmax, vf.index_select(0, cols[j]), out=vmax)
            vmax = vmax.view(B, N, C)
        else:
            # Same value; the backward is a scatter over B x N x C (the winners) instead of B x N x k x C.
            with torch.no_grad():
                arg = vf.index_select(0, flat.reshape(-1)).view(B * N, k, C).max(dim=1).indices  # (B N, C)
                src = torch.gather(flat, 1, arg)  # row of vf that wins channel c at point i
            vmax = vf.gather(0, src).view(B, N, C)
        return F.leaky_relu(vmax + u, 0.2)

    def forward(self, z: torch.Tensor, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        return z + self.out(F.silu(self.mid(self.edge_features(z, x, idx))))


class Denoiser(nn.Module):
    """eps_theta(x_t, t, c) -> (B, N, 3), permutation-equivariant over the N points.

    x_t : (B, N, 3) float32, model space (mm / coord_scale_mm).
    t : int or (B,) long, 0..T-1 (diffusers index convention).
    cond : ``Condition`` of batch B, or None (fully unconditional).
    drop_mask : optional (B,) bool; True rows use the null condition
    (classifier-free guidance / condition dropout).
    """

    def __init__(self, config: DenoiserConfig | None = None) -> None:
        super().__init__()
        cfg = config if config is not None else DenoiserConfig()
        self.config = cfg
        W, L, C = cfg.width, cfg.latent_width, cfg.cond_dim
        # 1. Timestep embedding.
        self.time_mlp = _MLP(cfg.time_dim, cfg.time_dim, cfg.time_dim)
        self.time_to_point = nn.Linear(cfg.time_dim, W)
        # 2. Condition tokens: h_c (two-layer MLP on [c * mask, mask]), category, labels.
        self.param_mlp = _MLP(2 * N_PARAMS, cfg.cond_hidden, C)
        self.category_embed = nn.Embedding(NO_CATEGORY + 1, C)
        self.label_proj = nn.Linear(N_LABELS, C)
        self.label_null = nn.Parameter(torch.zeros(C))
        self.token_type = nn.Parameter(torch.randn(3, C) * 0.02)
        # 1'. Per-point encoder.
        self.point_in = _MLP(3, W, W)
        # 3. Formula 7 (on the way in and on the way out).
        self.cond_attn_in = ConditionAttention(W, C, cfg.cond_heads, cfg.cond_head_dim)
        self.cond_attn_out = ConditionAttention(W, C, cfg.cond_heads, cfg.cond_head_dim)
        # 4. Latent read.
        self.latents = nn.Parameter(torch.randn(cfg.n_latents, L) * 0.02)
        self.time_to_latent = nn.Linear(cfg.time_dim, L)
        self.read = _CrossAttention(L, W, L, cfg.latent_heads)
        self.read_mlp_norm = nn.LayerNorm(L)
        self.read_mlp = _MLP(L, int(round(L * cfg.latent_mlp_ratio)), L)
        # 5. Latent blocks.
        self.cond_to_latent = nn.Linear(C, L)
        self.blocks = nn.ModuleList(
            _LatentBlock(L, cfg.latent_heads, cfg.latent_mlp_ratio, cfg.time_dim) for _ in range(cfg.latent_layers)
        )
        # 6. Latent write + per-point MLP.
        self.write = _CrossAttention(W, L, L, cfg.latent_heads)
        self.point_mlp_norm = nn.LayerNorm(W)
        self.point_mlp = _MLP(W, int(round(W * cfg.point_mlp_ratio)), W)
        # 6'. Local k-NN edge blocks over the noisy points (none in v1).
        self.local = nn.ModuleList(
            LocalBlock(W, cfg.local_width, cfg.local_rel_scale) for _ in range(cfg.local_blocks)
        )
        # 7. Head, with adaptive LayerNorm on the timestep.
        self.head_norm = nn.LayerNorm(W)  # affine: the CPU kernel with weights is ~2x faster
        self.head_ada = nn.Linear(cfg.time_dim, 2 * W)
        nn.init.zeros_(self.head_ada.weight)
        nn.init.zeros_(self.head_ada.bias)
        self.head = nn.Linear(W, 3)

    # -- pieces -------------------------------------------------------------
    def condition_tokens(self, cond: Condition | None, batch_size: int, drop_mask: torch.Tensor | None = None
                         ) -> torch.Tensor:
        """(B, 3, cond_dim): [h_c, category embedding, label embedding] (+ a learned type vector)."""
        if cond is None:
            cond = Condition.null(batch_size, device=self.latents.device)
        if cond.batch_size != batch_size:
            raise SpecError(f"condition batch {cond.batch_size} does not match the point batch {batch_size}")
        if drop_mask is not None:
            if drop_mask.shape != (batch_size,) or drop_mask.dtype != torch.bool:
                raise SpecError(f"drop_mask must be ({batch_size},) bool, got {tuple(drop_mask.shape)}")
            cond = cond.where(~drop_mask.to(cond.params.device))
        m = cond.param_mask
        c = torch.where(m, cond.params, torch.zeros_like(cond.params)).to(self.latents.dtype)
        h_c = self.param_mlp(torch.cat([c, m.to(c.dtype)], dim=-1))
        cat = self.category_embed(cond.category)
        lab = torch.where(
            cond.label_mask[:, None], self.label_proj(cond.labels.to(c.dtype)), self.label_null.expand(batch_size, -1)
        )
        return torch.stack([h_c, cat, lab], dim=1) + self.token_type

    def _check_inputs(self, x: torch.Tensor, t: int | torch.Tensor) -> torch.Tensor:
        if not isinstance(x, torch.Tensor) or x.ndim != 3 or x.shape[-1] != 3 or not x.dtype.is_floating_point:
            shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise PointCloudError(f"x_t must be a (B, N, 3) float tensor, got {shape}")
        if x.shape[1] < 1:
            raise PointCloudError("x_t has no points")
        B = x.shape[0]
        if isinstance(t, int) and not isinstance(t, bool):
            tt = torch.full((B,), t, dtype=torch.long, device=x.device)
        elif isinstance(t, torch.Tensor) and not t.dtype.is_floating_point and t.dtype != torch.bool:
            tt = t.to(torch.long).reshape(-1).expand(B) if t.numel() == 1 else t.to(torch.long)
            if tt.shape != (B,):
                raise SpecError(f"t must be an int or a (B,) = ({B},) integer tensor, got {tuple(t.shape)}")
        else:
            raise SpecError(f"t must be an int or an integer tensor, got {t!r}")
        T = self.config.num_train_timesteps
        if int(tt.min()) < 0 or int(tt.max()) >= T:
            raise SpecError(f"t must be in [0, {T - 1}], got min {int(tt.min())} max {int(tt.max())}")
        return tt

    def forward(
        self,
        x_t: torch.Tensor,
        t: int | torch.Tensor,
        cond: Condition | None = None,
        drop_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        tt = self._check_inputs(x_t, t)
        B = x_t.shape[0]
        # 1. Timestep embedding and per-point features.
        temb = self.time_mlp(timestep_embedding(tt, self.config.time_dim))
        z = self.point_in(x_t) + self.time_to_point(temb)[:, None]
        # 2. Condition tokens.
        tokens = self.condition_tokens(cond, B, drop_mask)
        # 3. Formula 7 on the point features.
        z = self.cond_attn_in(z, tokens)
        # 4. Latents read the points.
        lat = self.latents[None].expand(B, -1, -1) + self.time_to_latent(temb)[:, None]
        lat = lat + self.read(lat, z)
        lat = lat + self.read_mlp(self.read_mlp_norm(lat))
        # 5. Latent blocks, with the condition tokens as extra keys.
        ctx = self.cond_to_latent(tokens)
        for blk in self.blocks:
            lat = blk(lat, ctx, temb)
        # 6. Points read the latents back; per-point MLP.
        z = z + self.write(z, lat)
        z = z + self.point_mlp(self.point_mlp_norm(z))
        # 6'. Local blocks: each point sees its k nearest noisy neighbours (one graph for all blocks).
        if len(self.local):
            idx = knn_indices(x_t, self.config.local_k)
            for blk in self.local:
                z = blk(z, x_t, idx)
        # 7. Formula 7 again, then the head.
        z = self.cond_attn_out(z, tokens)
        shift, scale = self.head_ada(temb)[:, None].chunk(2, dim=-1)
        return self.head(self.head_norm(z) * (1 + scale) + shift)
