"""A learned retrieval relocalizer that interpolates (issue 27; Sattler et al., CVPR 2019: absolute
pose regression behaves like image retrieval, so a learned retrieval method is both the floor to
beat and a candidate method).

``retrieval-compact``: the compact backbone (:class:`~eventpose.models.compact.CompactBackbone`)
gives a global descriptor (L2-normalised, ``descriptor_dim``) and an embedding (``embedding_dim``)
of an event image. The index is the training windows' descriptors, embeddings and (normalised)
poses, held as registered buffers, so it is saved in every checkpoint's state_dict and exported to
ONNX with the graph. A query is answered from its ``num_neighbours`` nearest training windows by
descriptor (cosine similarity = matmul, then topk):

- ``fusion = "relative"``: a relative-pose head on each (query, neighbour) pair of embeddings
  predicts the neighbour-to-query relative pose (translation in the neighbour's frame, metres
  over the mean position std; rotation quaternion ``dq``); composed with the neighbour's pose
  (:func:`compose_poses`: ``p = p_n + R(q_n) t``, ``q = q_n * dq``), so the answer can lie between
  and beyond the training poses;
- ``fusion = "mean"`` (the ablation): the neighbours' own poses, no relative head.

The candidates are fused with weights softmax(similarity / temperature) (the temperature is
learnt), positions by the weighted mean and quaternions by the normalised, sign-aligned weighted
sum (:func:`fuse_poses`). A query whose nearest descriptor is the same as an indexed one
(similarity >= 1 - ``match_tolerance``) returns that window's pose exactly: a training window
queried against the index gets its own training pose.

Poses follow the data pipeline's target convention (:class:`~eventpose.data.datasets.PoseNormalizer`):
(B, 7) = [p normalised per axis by the training part's mean and std, q (qx qy qz qw)]. The
relative translation is metric, so the model keeps the normaliser's ``position_std`` as a
buffer (:meth:`RetrievalRelocalizer.set_target_normalizer`).

Training (the hooks :mod:`eventpose.training.train` calls where a model has them):
``training_loss(x, y, pose_loss)`` on a batch: a listwise soft-contrastive metric loss (each
image's softmax of descriptor similarities over the other batch members matched, by KL, to the
softmax of minus their pose distances over ``pose_temperature``), plus, for the relative head,
the pose loss of each (query, neighbour) pair's composed pose, the neighbours being the
``train_neighbours`` batch members nearest in pose (``train_pairs = "index"``: the indexed
training windows nearest in pose, itself excluded, with the embeddings the last index build
stored, once there is one; so the pairs are as near as a query's neighbours at test time), and of
their fused pose; for the mean fusion,
the pose loss of the similarity-weighted mean of the ``num_neighbours`` most similar batch
members. ``build_index(datasets, device)``: the index from the training windows (no
augmentation), called before each validation and the last checkpoint, so best.pt and last.pt
hold the index of their own weights.

Before :meth:`~RetrievalRelocalizer.build_index`, the index holds ``num_neighbours`` placeholder
entries (zero descriptors and embeddings, the mean position and no rotation), so a fresh model
runs (timing, the benchmarks) and predicts about the mean pose.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from eventpose.models.compact import DEFAULT_CHANNELS, CompactBackbone
from eventpose.models.registry import register_model

#: the fusions of the neighbours: the relative head's composed poses, or their own poses (ablation)
FUSIONS = ("relative", "mean")
#: where the relative head's training pairs come from: the batch, or the last index build
TRAIN_PAIRS = ("batch", "index")
#: the buffers that make the index (their first dimension is the number of indexed windows)
INDEX_BUFFERS = ("index_descriptors", "index_embeddings", "index_poses")


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a * b`` of (*, 4) quaternions (x, y, z, w), broadcast; R(a*b) = R(a) R(b)
    (torch's twin of :func:`eventpose.geometry.quaternion_multiply`)."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack([aw * bx + ax * bw + ay * bz - az * by,
                        aw * by - ax * bz + ay * bw + az * bx,
                        aw * bz + ax * by - ay * bx + az * bw,
                        aw * bw - ax * bx - ay * by - az * bz], dim=-1)


def _cross(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    ux, uy, uz = u.unbind(-1)
    vx, vy, vz = v.unbind(-1)
    return torch.stack([uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx], dim=-1)


def rotate_vectors(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """R(q) v for unit (*, 4) quaternions ``q`` (x, y, z, w) and (*, 3) vectors ``v``, broadcast."""
    u, w = q[..., :3], q[..., 3:]
    uv = _cross(u, v)
    return v + 2.0 * (w * uv + _cross(u, uv))


def relative_poses(reference: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """(*, 7) the pose of ``poses`` in the frame of ``reference`` (both (*, 7) [p (m), unit q]):
    translation ``R(q_r)^T (p - p_r)``, rotation ``q_r^-1 * q``; :func:`compose_poses`' inverse."""
    conj = reference[..., 3:] * reference.new_tensor([-1.0, -1.0, -1.0, 1.0])
    return torch.cat([rotate_vectors(conj, poses[..., :3] - reference[..., :3]),
                      quaternion_multiply(conj, poses[..., 3:])], dim=-1)


def compose_poses(reference: torch.Tensor, relative: torch.Tensor) -> torch.Tensor:
    """(*, 7) ``reference`` (*, 7) [p (m), unit q] moved by ``relative`` (*, 7) [t (m) in the
    reference's frame, unit dq]: ``[p + R(q) t, q * dq]``.

    >>> ref = torch.tensor([1.0, 0, 0, 0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    >>> rel = torch.tensor([1.0, 0, 0, 0, 0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    >>> [round(v, 4) + 0.0 for v in compose_poses(ref, rel).tolist()]  # 90 deg about z, twice
    [1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    """
    return torch.cat([reference[..., :3] + rotate_vectors(reference[..., 3:], relative[..., :3]),
                      quaternion_multiply(reference[..., 3:], relative[..., 3:])], dim=-1)


def fuse_poses(candidates: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """(B, 7) the weighted fusion of ``candidates`` (B, K, 7) [p, q] with ``weights`` (B, K)
    (summing to 1): the weighted mean position and the normalised weighted sum of the quaternions,
    each first given the sign that agrees with the first candidate's (q and -q are one rotation),
    made canonical (qw >= 0). Unit quaternions in, a unit quaternion out."""
    w = weights[..., None]
    position = (candidates[..., :3] * w).sum(dim=1)
    q = candidates[..., 3:]
    sign = torch.where((q * q[:, :1]).sum(dim=-1, keepdim=True) < 0, -1.0, 1.0)
    q = (q * sign * w).sum(dim=1)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True).clamp_min(1e-12)
    q = torch.where(q[..., 3:] < 0, -q, q)
    return torch.cat([position, q], dim=-1)


def pose_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(A, B) distances between the poses ``a`` (A, 7) and ``b`` (B, 7) in the target convention:
    ||p_a - p_b|| + min(||q_a - q_b||, ||q_a + q_b||), the pose loss's two terms (beta 1)."""
    position = torch.cdist(a[:, :3], b[:, :3])
    minus = torch.cdist(a[:, 3:], b[:, 3:])
    plus = torch.cdist(a[:, 3:], -b[:, 3:])
    return position + torch.minimum(minus, plus)


class RelativePoseHead(nn.Module):
    """(query (*, E), neighbour (*, E)) embeddings -> (*, 7) the neighbour-to-query relative pose:
    [t (3, in units of ``scale`` metres, the neighbour's frame), dq (4, unit)]. Starts near the
    identity (a small last layer), so an untrained head answers the neighbour's pose."""

    def __init__(self, embedding_dim: int, fc_dim: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(3 * embedding_dim, fc_dim), nn.ReLU(inplace=True), nn.Linear(fc_dim, fc_dim),
                                 nn.ReLU(inplace=True), nn.Linear(fc_dim, 7))
        nn.init.normal_(self.mlp[-1].weight, std=1e-3)
        nn.init.zeros_(self.mlp[-1].bias)
        self.register_buffer("identity", torch.tensor([0.0, 0.0, 0.0, 1.0]))

    def forward(self, query: torch.Tensor, neighbour: torch.Tensor) -> torch.Tensor:
        out = self.mlp(torch.cat([query, neighbour, query - neighbour], dim=-1))
        dq = out[..., 3:] + self.identity
        dq = dq / torch.linalg.vector_norm(dq, dim=-1, keepdim=True).clamp_min(1e-12)
        return torch.cat([out[..., :3], dq], dim=-1)


class RetrievalRelocalizer(nn.Module):
    """``(B, C, H, W)`` -> ``(B, 7)`` from the index of training windows; see the module docstring."""

    def __init__(self, backbone: CompactBackbone, input_size: tuple[int, int], *, descriptor_dim: int,
                 embedding_dim: int, num_neighbours: int, fusion: str, fc_dim: int, temperature: float,
                 pose_temperature: float, metric_weight: float, train_neighbours: int,
                 match_tolerance: float, embedding_backbone: CompactBackbone | None = None,
                 train_pairs: str = "batch") -> None:
        super().__init__()
        if fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {', '.join(FUSIONS)}, got {fusion!r}")
        if num_neighbours < 1 or train_neighbours < 1:
            raise ValueError(f"num_neighbours and train_neighbours must be at least 1, got {num_neighbours}, "
                             f"{train_neighbours}")
        if temperature <= 0 or pose_temperature <= 0:
            raise ValueError(f"temperatures must be positive, got {temperature}, {pose_temperature}")
        self.backbone = backbone
        self.input_size = tuple(input_size)
        self.fusion = fusion
        self.num_neighbours = int(num_neighbours)
        self.train_neighbours = int(train_neighbours)
        if train_pairs not in TRAIN_PAIRS:
            raise ValueError(f"train_pairs must be one of {', '.join(TRAIN_PAIRS)}, got {train_pairs!r}")
        self.train_pairs = train_pairs
        self.pose_temperature = float(pose_temperature)
        self.metric_weight = float(metric_weight)
        self.match_tolerance = float(match_tolerance)
        self.descriptor = nn.Linear(backbone.feature_dim, descriptor_dim)
        self.log_temperature = nn.Parameter(torch.tensor(math.log(temperature)))
        relative = fusion == "relative"
        self.embedding_backbone = embedding_backbone if relative else None
        self.embedding = nn.Linear(backbone.feature_dim, embedding_dim) if relative else None
        self.relative_head = RelativePoseHead(embedding_dim, fc_dim) if relative else None
        self.register_buffer("position_std", torch.ones(3))
        placeholder = torch.zeros(self.num_neighbours, 7)
        placeholder[:, 6] = 1.0
        self.register_buffer("index_descriptors", torch.zeros(self.num_neighbours, descriptor_dim))
        self.register_buffer("index_embeddings", torch.zeros(self.num_neighbours, embedding_dim if relative else 0))
        self.register_buffer("index_poses", placeholder)
        self.register_buffer("index_ready", torch.tensor(False))  # True once build_index / set_index ran

    # -- the parts ---------------------------------------------------------------------------
    def describe(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``x`` (B, C, H, W) -> (descriptors (B, D) unit, embeddings (B, E); E = 0 for the mean fusion)."""
        feature = self.backbone(x)
        descriptor = F.normalize(self.descriptor(feature), dim=-1)
        if self.embedding is None:
            return descriptor, feature[:, :0]
        if self.embedding_backbone is not None:
            feature = self.embedding_backbone(x)
        embedding = self.embedding(feature)
        return descriptor, embedding

    @property
    def num_indexed(self) -> int:
        """Windows in the index (the placeholder's before :meth:`build_index`)."""
        return int(self.index_poses.shape[0])

    def _metres(self) -> torch.Tensor:
        return self.position_std.mean()

    def candidates(self, embeddings: torch.Tensor, neighbour_embeddings: torch.Tensor,
                   neighbour_poses: torch.Tensor) -> torch.Tensor:
        """(B, K, 7) each neighbour's answer for its query, in the target convention: the relative
        head's pose composed with the neighbour's (``neighbour_poses`` (B, K, 7), embeddings
        (B, E) and (B, K, E)); for the mean fusion, the neighbours' poses."""
        if self.relative_head is None:
            return neighbour_poses
        query = embeddings[:, None].expand_as(neighbour_embeddings)
        relative = self.relative_head(query, neighbour_embeddings)
        scale = self._metres()
        relative = torch.cat([relative[..., :3] * scale, relative[..., 3:]], dim=-1)  # metres
        metric = torch.cat([neighbour_poses[..., :3] * self.position_std, neighbour_poses[..., 3:]], dim=-1)
        composed = compose_poses(metric, relative)
        return torch.cat([composed[..., :3] / self.position_std, composed[..., 3:]], dim=-1)

    def _search(self, descriptors: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        similarity = descriptors @ self.index_descriptors.T
        return similarity.topk(min(k, self.num_indexed), dim=1)

    # -- inference ---------------------------------------------------------------------------
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C, H, W) -> (B, 7) poses in the target convention (unit canonical q)."""
        descriptors, embeddings = self.describe(x)
        similarity, index = self._search(descriptors, self.num_neighbours)
        poses = self.index_poses[index]
        neighbours = self.index_embeddings[index] if self.relative_head is not None else embeddings[:, None]
        candidates = self.candidates(embeddings, neighbours, poses)
        weights = torch.softmax(similarity / self.log_temperature.exp(), dim=1)
        fused = fuse_poses(candidates, weights)
        exact = similarity[:, :1] >= 1.0 - self.match_tolerance
        return torch.where(exact, poses[:, 0], fused)

    @torch.no_grad()
    def nearest_poses(self, x: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C, H, W) -> (B, 7): the pose of each image's nearest indexed window by
        descriptor (k = 1, no relative head): the learned nearest-image floor."""
        descriptors, _ = self.describe(x)
        _, index = self._search(descriptors, 1)
        return self.index_poses[index[:, 0]]

    # -- training hooks ----------------------------------------------------------------------
    def set_target_normalizer(self, normalizer) -> None:
        """Keep ``normalizer``'s (a :class:`~eventpose.data.datasets.PoseNormalizer`) per-axis
        position std (m), with which the relative translation is metric."""
        self.position_std.copy_(torch.as_tensor(normalizer.position_std, dtype=self.position_std.dtype))

    def metric_loss(self, descriptors: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
        """Scalar: the mean over the batch of KL(softmax(-pose distance / pose_temperature) ||
        softmax(descriptor similarity / temperature)), over the other batch members."""
        batch = len(targets)
        off = ~torch.eye(batch, dtype=torch.bool, device=targets.device)
        distance = pose_distances(targets, targets)
        target = torch.softmax((-distance / self.pose_temperature).masked_fill(~off, -math.inf), dim=1)
        logits = (descriptors @ descriptors.T / self.log_temperature.exp()).masked_fill(~off, -math.inf)
        log_p = torch.log_softmax(logits, dim=1)
        terms = torch.where(target > 0, target * (torch.log(target.clamp_min(1e-30)) - log_p), 0.0)
        return terms.masked_fill(~off, 0.0).sum(dim=1).mean()

    def training_loss(self, x: torch.Tensor, y: torch.Tensor, pose_loss) -> torch.Tensor:
        """Scalar loss of a batch (``x`` (B, C, H, W), ``y`` (B, 7) targets); ``pose_loss(pred
        (M, 7), target (M, 7)) -> scalar`` (the run's configured loss). See the module docstring."""
        descriptors, embeddings = self.describe(x)
        batch = len(y)
        if batch < 2:  # no pairs in a batch of one: a zero that reaches every parameter (as DDP wants)
            return (descriptors.sum() + embeddings.sum()) * 0.0 + sum(p.sum() for p in self.parameters()) * 0.0
        loss = self.metric_weight * self.metric_loss(descriptors, y)
        eye = torch.eye(batch, dtype=torch.bool, device=y.device)
        similarity = (descriptors @ descriptors.T).masked_fill(eye, -2.0)
        if self.relative_head is not None and self.train_pairs == "index" and self.num_indexed > 1 and bool(self.index_ready):
            loss = loss + self._indexed_pairs_loss(descriptors, embeddings, y, pose_loss)
            return loss
        if self.relative_head is not None:
            k = min(self.train_neighbours, batch - 1)
            index = pose_distances(y, y).detach().masked_fill(eye, math.inf).topk(k, dim=1, largest=False).indices
        else:
            k = min(self.num_neighbours, batch - 1)
            index = similarity.topk(k, dim=1).indices
        candidates = self.candidates(embeddings, embeddings[index], y[index])
        weights = torch.softmax(similarity.gather(1, index) / self.log_temperature.exp(), dim=1)
        loss = loss + pose_loss(fuse_poses(candidates, weights), y)
        if self.relative_head is not None:
            loss = loss + pose_loss(candidates.reshape(-1, 7), y[:, None].expand(-1, k, -1).reshape(-1, 7))
        return loss

    def _indexed_pairs_loss(self, descriptors, embeddings, y, pose_loss) -> torch.Tensor:
        """The relative head's pair and fused losses on the indexed windows nearest each target in
        pose (the same pose, itself, excluded), their stored embeddings held fixed."""
        distance = pose_distances(y, self.index_poses)
        distance = distance.masked_fill(distance < 1e-6, math.inf)
        k = min(self.train_neighbours, self.num_indexed - 1)
        index = distance.topk(k, dim=1, largest=False).indices
        candidates = self.candidates(embeddings, self.index_embeddings[index], self.index_poses[index])
        similarity = (descriptors[:, None] * self.index_descriptors[index]).sum(dim=-1)
        weights = torch.softmax(similarity / self.log_temperature.exp(), dim=1)
        return (pose_loss(fuse_poses(candidates, weights), y)
                + pose_loss(candidates.reshape(-1, 7), y[:, None].expand(-1, k, -1).reshape(-1, 7)))

    @torch.no_grad()
    def set_index(self, descriptors: torch.Tensor, embeddings: torch.Tensor, poses: torch.Tensor) -> None:
        """Make the index ``descriptors`` (N, D) unit, ``embeddings`` (N, E), ``poses`` (N, 7) in the
        target convention (N >= 1)."""
        if len(poses) == 0 or not len(descriptors) == len(embeddings) == len(poses):
            raise ValueError(f"an index needs N >= 1 rows of each, got {len(descriptors)}, {len(embeddings)}, "
                             f"{len(poses)}")
        for name, value in zip(INDEX_BUFFERS, (descriptors, embeddings, poses)):
            old = getattr(self, name)
            setattr(self, name, value.detach().to(device=old.device, dtype=old.dtype).contiguous())
        self.index_ready.fill_(True)

    @torch.no_grad()
    def build_index(self, datasets, device: str | torch.device = "cpu", batch_size: int = 64) -> None:
        """The index from every window of ``datasets`` (the training part's
        :class:`~eventpose.data.datasets.EventWindowDataset`, read without augmentation) and
        their targets, in eval mode (the mode the model was in is restored)."""
        was_training = self.training
        self.eval()
        parts: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        for ds in datasets:
            for start in range(0, len(ds), batch_size):
                positions = np.arange(start, min(start + batch_size, len(ds)))
                descriptors, embeddings = self.describe(ds.images(positions).to(device))
                parts.append((descriptors.float(), embeddings.float(), ds.targets(positions).to(device)))
        self.set_index(*(torch.cat(column) for column in zip(*parts)))
        self.train(was_training)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        for name in INDEX_BUFFERS:  # an index of another size: take its shape first
            saved = state_dict.get(prefix + name)
            own = getattr(self, name)
            if saved is not None and saved.dim() == own.dim() and saved.shape != own.shape:
                setattr(self, name, torch.empty(saved.shape, dtype=own.dtype, device=own.device))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


@register_model("retrieval-compact")
def retrieval_compact(
    in_channels: int = 1,
    input_size: tuple[int, int] = (180, 240),
    channels: tuple[int, ...] = DEFAULT_CHANNELS,
    width: float = 1.0,
    depth: int = 1,
    feature_dim: int = 512,
    descriptor_dim: int = 128,
    embedding_dim: int = 128,
    num_neighbours: int = 4,
    fusion: str = "relative",
    fc_dim: int = 256,
    temperature: float = 0.05,
    pose_temperature: float = 0.1,
    metric_weight: float = 1.0,
    train_neighbours: int = 4,
    match_tolerance: float = 1e-5,
    norm: str = "batch",
    branches: int = 1,
    train_pairs: str = "batch",
) -> nn.Module:
    """Learned retrieval with a relative-pose head on the k nearest training windows (interpolates).

    ``(B, in_channels, 180, 240)`` -> ``(B, 7)`` from an index of the training windows (buffers,
    built after training); ``fusion`` "relative" (composed relative poses) or "mean" (the
    neighbours' weighted mean pose: the ablation); ``num_neighbours`` k at query time,
    ``train_neighbours`` the pairs per image in training. Backbone as splstm-compact's;
    ``branches`` 2: a second backbone for the relative head's embedding, so retrieval and relative
    pose do not compete for one backbone's features (the mean fusion has no embedding: one backbone).
    ``train_pairs``: the relative head's training pairs from the batch or from the last index build.
    """
    if branches not in (1, 2):
        raise ValueError(f"branches must be 1 or 2, got {branches}")

    def backbone() -> CompactBackbone:
        return CompactBackbone(in_channels, input_size, tuple(channels), width, depth, feature_dim, norm)

    first = backbone()
    second = backbone() if branches == 2 and fusion == "relative" else None
    return RetrievalRelocalizer(first, input_size, descriptor_dim=descriptor_dim, embedding_dim=embedding_dim,
                                num_neighbours=num_neighbours, fusion=fusion, fc_dim=fc_dim, temperature=temperature,
                                pose_temperature=pose_temperature, metric_weight=metric_weight,
                                train_neighbours=train_neighbours, match_tolerance=match_tolerance,
                                embedding_backbone=second, train_pairs=train_pairs)
