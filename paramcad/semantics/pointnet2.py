"""PointNet++ multi-label classifier (paper section II.B.1, Formula 4), plain PyTorch.

Encoder (Qi et al. 2017, "PointNet++", single-scale grouping):

1. Set abstraction (SA) level: farthest-point sampling picks ``npoint``
   centroids; a ball query gathers up to ``nsample`` neighbours within
   ``radius`` of each (the first neighbour repeats where fewer are found);
   a shared mini-PointNet (1x1 MLP on [relative xyz, features]) and a max
   pool give each centroid a feature.
2. Two SA levels, then a global SA (all points, one group) -> the 128-d
   feature F of the paper (k = 128).

Head: the structured geometric vector (``paramcad.semantics.features``),
standardised, through one linear layer, is concatenated with F, and a
three-layer fully connected network gives 50 logits; sigmoid gives the label
probabilities y^ in [0, 1]^50 and the loss is the binary cross-entropy of
Formula 4, -sum_j y_j log y^_j + (1 - y_j) log(1 - y^_j), averaged.

Clouds are centred and scaled to the unit ball before the encoder (size is
in the structured vector). No CUDA extensions: FPS is a loop over centroids
vectorised over the batch, ball query a masked sort.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

__all__ = [
    "PointNet2Config",
    "farthest_point_sample",
    "ball_query",
    "gather",
    "normalise_cloud",
    "SetAbstraction",
    "PointNet2Encoder",
    "LabelClassifier",
    "bce_loss",
]


@dataclass(frozen=True)
class PointNet2Config:
    """Sizes of the classifier (defaults: the shipped model)."""

    # (npoint, radius in the unit ball, nsample, mini-PointNet widths); sized so
    # that 3,000 steps of 16 clouds x 1,024 points train in ~13 min on one CPU thread
    sa1: tuple[int, float, int, tuple[int, ...]] = (128, 0.25, 16, (32, 32, 64))
    sa2: tuple[int, float, int, tuple[int, ...]] = (32, 0.5, 16, (64, 128))
    global_mlp: tuple[int, ...] = (128, 128)
    n_features: int = 24  # structured vector length (len(FEATURE_NAMES))
    feature_hidden: int = 64
    head: tuple[int, ...] = (128, 64)  # two hidden FC layers + the output layer = three
    n_labels: int = 50
    dropout: float = 0.3
    feature_mean: tuple[float, ...] = field(default=())  # standardisation of the structured vector
    feature_std: tuple[float, ...] = field(default=())

    def as_dict(self) -> dict[str, object]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> "PointNet2Config":
        def tup(v: object) -> object:
            return tuple(tup(x) for x in v) if isinstance(v, list) else v  # type: ignore[union-attr]

        return cls(**{k: tup(v) for k, v in d.items()})  # type: ignore[arg-type]


def farthest_point_sample(xyz: torch.Tensor, npoint: int) -> torch.Tensor:
    """(B, N, 3) -> (B, npoint) long indices; deterministic start at point 0."""
    b, n, _ = xyz.shape
    npoint = min(npoint, n)
    idx = torch.zeros(b, npoint, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), float("inf"), device=xyz.device)
    far = torch.zeros(b, dtype=torch.long, device=xyz.device)
    ar = torch.arange(b, device=xyz.device)
    for i in range(npoint):
        idx[:, i] = far
        c = xyz[ar, far].unsqueeze(1)
        dist = torch.minimum(dist, ((xyz - c) ** 2).sum(-1))
        far = dist.argmax(-1)
    return idx


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, ...) long -> (B, ..., C)."""
    b = x.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


def ball_query(xyz: torch.Tensor, centres: torch.Tensor, radius: float, nsample: int) -> torch.Tensor:
    """Indices (B, S, nsample) of up to ``nsample`` points of xyz within ``radius`` of each centre.

    The nearest points are taken first; slots beyond those found repeat the
    nearest one (the centre itself, which is always in range).
    """
    d2 = torch.cdist(centres, xyz) ** 2  # (B, S, N)
    k = min(nsample, xyz.shape[1])
    dk, ik = torch.topk(d2, k, dim=-1, largest=False)
    return torch.where(dk <= radius * radius, ik, ik[..., :1].expand_as(ik))


def normalise_cloud(xyz: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) centred at the bounding-box centre, scaled into the unit ball."""
    lo, hi = xyz.min(dim=1, keepdim=True).values, xyz.max(dim=1, keepdim=True).values
    q = xyz - (lo + hi) / 2
    r = q.norm(dim=-1).max(dim=1, keepdim=True).values.unsqueeze(-1)
    return q / r.clamp_min(1e-9)


def _mlp(dims: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(dims[:-1], dims[1:]):
        layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.ReLU()]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """One SA level: FPS + ball query + shared mini-PointNet + max pool (npoint None: global)."""

    def __init__(self, npoint: int | None, radius: float, nsample: int, in_ch: int, mlp: tuple[int, ...]) -> None:
        super().__init__()
        self.npoint, self.radius, self.nsample = npoint, radius, nsample
        self.mlp = _mlp((in_ch + 3, *mlp))

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """xyz (B, N, 3), feats (B, N, C) or None -> centres (B, S, 3), features (B, S, C')."""
        if self.npoint is None:
            centres = xyz.mean(dim=1, keepdim=True)
            grouped = (xyz - centres).unsqueeze(1)  # (B, 1, N, 3)
            g = grouped if feats is None else torch.cat([grouped, feats.unsqueeze(1)], dim=-1)
        else:
            cidx = farthest_point_sample(xyz, self.npoint)
            centres = gather(xyz, cidx)
            nidx = ball_query(xyz, centres, self.radius, self.nsample)
            grouped = (gather(xyz, nidx) - centres.unsqueeze(2)) / self.radius
            g = grouped if feats is None else torch.cat([grouped, gather(feats, nidx)], dim=-1)
        return centres, self.mlp(g).max(dim=2).values


class PointNet2Encoder(nn.Module):
    """Two SA levels and a global one: (B, N, 3) -> (B, global_mlp[-1]) (the 128-d F)."""

    def __init__(self, config: PointNet2Config) -> None:
        super().__init__()
        n1, r1, s1, m1 = config.sa1
        n2, r2, s2, m2 = config.sa2
        self.sa1 = SetAbstraction(n1, r1, s1, 0, m1)
        self.sa2 = SetAbstraction(n2, r2, s2, m1[-1], m2)
        self.sa3 = SetAbstraction(None, 0.0, 0, m2[-1], config.global_mlp)

    def forward(self, xyz: torch.Tensor) -> torch.Tensor:
        x = normalise_cloud(xyz)
        c1, f1 = self.sa1(x, None)
        c2, f2 = self.sa2(c1, f1)
        _, f3 = self.sa3(c2, f2)
        return f3[:, 0]


class LabelClassifier(nn.Module):
    """PointNet++ feature + structured geometric vector -> 50 label logits."""

    def __init__(self, config: PointNet2Config) -> None:
        super().__init__()
        self.config = config
        self.encoder = PointNet2Encoder(config)
        self.features = nn.Sequential(nn.Linear(config.n_features, config.feature_hidden), nn.ReLU())
        dims = (config.global_mlp[-1] + config.feature_hidden, *config.head)
        layers: list[nn.Module] = []
        for a, b in zip(dims[:-1], dims[1:]):
            layers += [nn.Linear(a, b), nn.ReLU(), nn.Dropout(config.dropout)]
        layers.append(nn.Linear(dims[-1], config.n_labels))
        self.head = nn.Sequential(*layers)
        mean = torch.tensor(config.feature_mean or [0.0] * config.n_features, dtype=torch.float32)
        std = torch.tensor(config.feature_std or [1.0] * config.n_features, dtype=torch.float32)
        self.register_buffer("feature_mean", mean)
        self.register_buffer("feature_std", std.clamp_min(1e-6))

    def forward(self, xyz: torch.Tensor, feats: torch.Tensor) -> torch.Tensor:
        """xyz (B, N, 3) mm, feats (B, n_features) raw structured vectors -> (B, 50) logits."""
        f = self.features((feats - self.feature_mean) / self.feature_std)
        return self.head(torch.cat([self.encoder(xyz), f], dim=-1))


def bce_loss(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Formula 4: binary cross-entropy of sigmoid(logits) against 0/1 targets, mean over labels and batch."""
    return nn.functional.binary_cross_entropy_with_logits(logits, targets.float())
