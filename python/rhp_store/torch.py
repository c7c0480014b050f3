"""A PyTorch ``IterableDataset`` over an RHP store's windows (needs torch).

It streams the windows files one row group at a time (memory: a row group per worker), keeps
the windows of one split, and yields one window at a time as a dict of tensors shaped from
each column's ``rhp.shape`` (``ego_hist``: ``[16, 21]``); a ``DataLoader`` batches them. With
several DataLoader workers the row groups are dealt out among them, each read by one worker
only.

>>> import torch                                                           # doctest: +SKIP
>>> from rhp_store import Store                                            # doctest: +SKIP
>>> ds = Store("demo-store").torch_dataset(split="train", datasets=["highD"])  # doctest: +SKIP
>>> batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=64)))     # doctest: +SKIP
>>> batch["ego_hist"].shape                                                # doctest: +SKIP
torch.Size([64, 16, 21])
"""

from __future__ import annotations

from typing import Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import pyarrow.parquet as pq
import torch
from torch.utils.data import IterableDataset, get_worker_info

from .store import Store, iter_row_groups

#: The columns yielded by default: the tensors the trainer reads and the window's labels.
DEFAULT_COLUMNS = (
    "ego_hist",
    "nbr_hist",
    "nbr_hist_mask",
    "ego_future",
    "nbr_endpoints",
    "nbr_endpoints_mask",
    "collision_in_5s",
    "collision_in_10s",
)


class WindowsDataset(IterableDataset):
    """The windows of `store` (a ``Store`` or a path) in `split` (``None``: every split), of
    `datasets` (default: all), with `columns` (default: [`DEFAULT_COLUMNS`]). Numeric columns
    become tensors; string columns (``dataset``, ``recording``, ``scenario``) stay strings.
    With `shuffle`, the row groups and the windows inside each come in a seeded order that
    changes with [`set_epoch`]."""

    def __init__(
        self,
        store,
        split: Optional[str] = "train",
        datasets: Optional[Sequence[str]] = None,
        columns: Optional[Sequence[str]] = None,
        shuffle: bool = False,
        seed: int = 0,
    ):
        super().__init__()
        self.store = store if isinstance(store, Store) else Store(store)
        self.split = split
        self.columns = list(columns) if columns is not None else list(DEFAULT_COLUMNS)
        self.shuffle = shuffle
        self.seed = seed
        self.epoch = 0
        files = self.store.files("windows", datasets)
        #: (file, row group) pairs, the units dealt out to the workers.
        self.units: List[Tuple[str, int]] = [
            (str(f), g) for f in files for g in range(pq.ParquetFile(f).num_row_groups)
        ]

    def set_epoch(self, epoch: int) -> None:
        """Sets the epoch whose order a shuffled dataset yields."""
        self.epoch = epoch

    def __iter__(self) -> Iterator[Dict[str, object]]:
        units = list(self.units)
        rng = np.random.default_rng([self.seed, self.epoch])
        if self.shuffle:
            rng.shuffle(units)
        info = get_worker_info()
        if info is not None:
            units = units[info.id :: info.num_workers]
        for path, group in units:
            for part in iter_row_groups(
                path, split=self.split, columns=self.columns, artifact="windows", row_groups=[group]
            ):
                rows = len(next(iter(part.values())))
                order = rng.permutation(rows) if self.shuffle else range(rows)
                tensors = {k: _tensor(v) for k, v in part.items()}
                for r in order:
                    yield {k: v[r] for k, v in tensors.items()}


def _tensor(values: np.ndarray):
    """A column as a tensor where numeric (strings stay a list)."""
    if values.dtype == object:
        return list(values)
    # Arrow's buffers are read-only: torch wants memory it may write.
    return torch.from_numpy(np.require(values, requirements=["C", "W"]))
