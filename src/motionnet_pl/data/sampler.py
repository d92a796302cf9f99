"""A shuffling sampler and a DataLoader that resume mid-epoch exactly where they stopped."""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import torch
from torch.utils.data import DataLoader, Sampler


# ------------------------------------------------------------------------- exact resume
def default_seed() -> int:
    """The run's seed as ``lightning.seed_everything`` left it (``PL_GLOBAL_SEED``), else 0."""
    return int(os.environ.get("PL_GLOBAL_SEED", 0))


class ResumableRandomSampler(Sampler[int]):
    """A random permutation per epoch, ``torch.randperm`` under the seed ``seed + epoch``.

    Lightning calls ``set_epoch`` every epoch. ``resume(epoch, skip)`` makes the next iteration
    of that epoch start at position ``skip`` of its permutation (the items already served).
    """

    def __init__(self, data_source: Any, seed: int | None = None) -> None:
        self.data_source = data_source
        self.seed = default_seed() if seed is None else int(seed)
        self.epoch = 0
        self._resume: tuple[int, int] | None = None

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def resume(self, epoch: int, skip: int) -> None:
        self.epoch = int(epoch)
        self._resume = (int(epoch), int(skip))

    def __len__(self) -> int:
        return len(self.data_source)

    def __iter__(self) -> Iterator[int]:
        g = torch.Generator().manual_seed(self.seed + self.epoch)
        order = torch.randperm(len(self.data_source), generator=g).tolist()
        skip = 0
        if self._resume is not None and self._resume[0] == self.epoch:
            skip = self._resume[1]
        self._resume = None
        yield from order[skip:]


class ResumableDataLoader(DataLoader):
    """A shuffling ``DataLoader`` whose position survives a checkpoint (Lightning's stateful
    loader protocol: ``state_dict`` is saved with the loops, ``load_state_dict`` on resume).

    Counts the batches it handed out in the current epoch, so workers' prefetching does not
    shift the resume point. Takes ``DataLoader``'s arguments, without ``shuffle``/``sampler``.
    """

    def __init__(self, dataset: Any, *args: Any, seed: int | None = None, **kwargs: Any) -> None:
        kwargs.pop("shuffle", None)
        kwargs.setdefault("sampler", ResumableRandomSampler(dataset, seed))
        super().__init__(dataset, *args, **kwargs)
        self._served = 0

    def __iter__(self) -> Iterator[Any]:
        base = super().__iter__()
        sampler = self.sampler

        def counted() -> Iterator[Any]:
            resume = getattr(sampler, "_resume", None)
            same_epoch = resume is not None and resume[0] == getattr(sampler, "epoch", None)
            start = resume[1] // max(self.batch_size or 1, 1) if same_epoch else 0
            self._served = start
            for batch in base:
                self._served += 1
                yield batch

        return counted()

    def state_dict(self) -> dict[str, int]:
        return {"epoch": int(getattr(self.sampler, "epoch", 0)), "batches": int(self._served)}

    def load_state_dict(self, state: dict[str, int]) -> None:
        if isinstance(self.sampler, ResumableRandomSampler):
            self.sampler.resume(state["epoch"], state["batches"] * (self.batch_size or 1))
        self._served = int(state["batches"])
