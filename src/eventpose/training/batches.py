"""Which training samples each optimiser step reads, on each process of a training.

An epoch is a list of *global* batches of ``batch_size`` samples, drawn from the seed
``[seed, epoch]`` (a permutation of all training samples, cut in order), the same on every
process whatever their number. Process ``rank`` of ``world_size`` reads its part of each global
batch (``numpy.array_split``: sizes differ by one at most) and weighs its mean loss by
``len(part) * world_size / len(batch)``: DistributedDataParallel averages the gradients over the
processes, so the step follows the gradient of the global batch's mean loss, as one process
reading the whole batch would. So the number of steps, the schedule and the optimiser's state do
not depend on the number of processes, and a run may resume on another number.

This is what ``torch.utils.data.DistributedSampler`` would do, but for two things that sampler
does otherwise: it pads the epoch with repeated samples (here each sample is read exactly once
per epoch), and its per-process batches make a global batch that changes with the number of
processes (here it never does). :meth:`GlobalBatchSampler.set_epoch` plays the same part as its.

A ragged last batch of one sample is skipped (it breaks BatchNorm); a process whose part of a
batch is empty (a last batch smaller than ``world_size``) reads the batch's first sample with
weight 0, so it still joins the gradient's all-reduce and adds nothing to it.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch


def num_batches(num_samples: int, batch_size: int) -> int:
    """How many batches :func:`global_batches` cuts ``num_samples`` samples into."""
    full, rest = divmod(num_samples, batch_size)
    return full + (1 if rest > 1 or (rest == 1 and full == 0) else 0)


def global_batches(num_samples: int, batch_size: int, rng: np.random.Generator) -> list[np.ndarray]:
    """The shuffled batches of an epoch: arrays of sample ids in ``[0, num_samples)``, each id
    in at most one batch (all of them but a ragged last batch of one)."""
    order = rng.permutation(num_samples)
    batches = []
    for start in range(0, len(order), batch_size):
        pick = order[start:start + batch_size]
        if len(pick) == 1 and batch_size > 1 and len(order) > 1:
            continue  # a ragged tail of one breaks BatchNorm: skip it
        batches.append(pick)
    return batches


@dataclass(frozen=True)
class Step:
    """One optimiser step of one process: its ``samples`` (ids into the concatenated training
    datasets) and the ``weight`` of their mean loss (0 for a stand-in sample, see the module doc)."""

    epoch: int
    index: int
    rank: int
    samples: np.ndarray
    weight: float


class GlobalBatchSampler(torch.utils.data.Sampler):
    """The :class:`Step` s of one process, epoch after epoch (see the module doc); a
    DataLoader with ``batch_size=None`` hands each to :class:`StepBatches`."""

    def __init__(self, num_samples: int, batch_size: int, seed: int, *, rank: int = 0, world_size: int = 1) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size}")
        self.num_samples, self.batch_size, self.seed = int(num_samples), int(batch_size), int(seed)
        self.rank, self.world_size = int(rank), int(world_size)
        self.epoch = 1

    def set_epoch(self, epoch: int) -> None:
        """Draw the batches of ``epoch`` (1-based) next."""
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return num_batches(self.num_samples, self.batch_size)

    def __iter__(self) -> Iterator[Step]:
        rng = np.random.default_rng([self.seed, self.epoch])
        for index, batch in enumerate(global_batches(self.num_samples, self.batch_size, rng)):
            part = np.array_split(batch, self.world_size)[self.rank]
            weight = len(part) * self.world_size / len(batch)
            if len(part) == 0:
                part, weight = batch[:1], 0.0
            yield Step(self.epoch, index, self.rank, part, weight)


class StepBatches(torch.utils.data.Dataset):
    """``step -> (images (B, C, H, W) float32, targets (B, 7) float32, weight)``: the samples of a
    :class:`Step` from ``datasets`` (EventWindowDatasets, concatenated in order). Augmented
    events are drawn from the seed ``[seed, epoch, step, rank, 1]``, so a DataLoader's workers
    draw them in any order alike."""

    def __init__(self, datasets: list, seed: int) -> None:
        self.datasets = list(datasets)
        self.seed = int(seed)
        self.owner = np.concatenate([np.full(len(d), i) for i, d in enumerate(self.datasets)])
        self.position = np.concatenate([np.arange(len(d)) for d in self.datasets])

    def __len__(self) -> int:
        return len(self.owner)

    def parts(self, samples: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """``samples`` as (dataset index, positions in it), dataset by dataset."""
        owner, position = self.owner[samples], self.position[samples]
        return [(int(i), position[owner == i]) for i in np.unique(owner)]

    def __getitem__(self, step: Step):
        rng = np.random.default_rng([self.seed, step.epoch, step.index, step.rank, 1])
        parts = self.parts(step.samples)
        samples = [self.datasets[i].samples(pos, rng) for i, pos in parts]
        x = torch.cat([s[0] for s in samples])
        y = torch.cat([s[1] for s in samples])
        return x, y, step.weight
