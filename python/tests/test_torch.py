"""The PyTorch dataset, where torch imports (skipped with the reason where it does not): the
windows it yields are those of the NumPy loader, in the same order without shuffling; with
shuffling and with several DataLoader workers every window comes exactly once."""

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch does not import here: the PyTorch dataset is not tested")

from rhp_store import Store  # noqa: E402
from rhp_store.torch import WindowsDataset  # noqa: E402


@pytest.fixture(scope="session")
def store(store_root):
    return Store(store_root)


def test_the_dataset_yields_the_loaders_windows(store):
    columns = ["ego_hist", "ego_future", "t0_frame", "recording", "collision_in_10s"]
    reference = store.windows(split="train", columns=columns)
    ds = WindowsDataset(store, split="train", columns=columns)
    loader = torch.utils.data.DataLoader(ds, batch_size=32)
    hist, future, frames, recordings = [], [], [], []
    for batch in loader:
        assert batch["ego_hist"].dtype == torch.float32
        assert batch["ego_hist"].shape[1:] == (16, 21)
        hist.append(batch["ego_hist"].numpy())
        future.append(batch["ego_future"].numpy())
        frames.append(batch["t0_frame"].numpy())
        recordings.extend(batch["recording"])
    assert np.array_equal(np.concatenate(hist), reference["ego_hist"])
    assert np.array_equal(np.concatenate(future), reference["ego_future"])
    assert np.array_equal(np.concatenate(frames), reference["t0_frame"])
    assert recordings == list(reference["recording"])


def test_shuffled_and_parallel_epochs_yield_every_window_once(store):
    columns = ["t0_frame", "ego_id", "recording"]
    reference = store.windows(split="train", columns=columns)
    keys = sorted(zip(reference["recording"], reference["ego_id"].tolist(), reference["t0_frame"].tolist()))

    def epoch(ds, workers):
        loader = torch.utils.data.DataLoader(ds, batch_size=16, num_workers=workers)
        got = []
        for b in loader:
            got.extend(zip(b["recording"], b["ego_id"].tolist(), b["t0_frame"].tolist()))
        return got

    ds = WindowsDataset(store, split="train", columns=columns, shuffle=True, seed=3)
    first = epoch(ds, 0)
    assert sorted(first) == keys
    ds.set_epoch(1)
    second = epoch(ds, 0)
    assert sorted(second) == keys
    if len(keys) > 2:
        assert first != second, "a shuffled dataset's epochs come in different orders"
    plain = WindowsDataset(store, split="train", columns=columns)
    assert sorted(epoch(plain, 2)) == keys
