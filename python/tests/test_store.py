"""rhp_store against the files themselves: every value the loader returns is checked against
pyarrow's own reading of the same file (flat lists indexed by hand), the shapes against the
schema's documented sizes, and the listings against the folders."""

import json
from pathlib import Path

import numpy as np
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from rhp_store import Store, StoreError, file_metadata, iter_row_groups, tensor_shape

# The windows' documented sizes (docs/artifacts.md): 16 history steps of 21 features, 25
# future steps of (x, y, vx, vy), 5 horizon ends.
HISTORY, FEATURES, FUTURE, HORIZONS = 16, 21, 25, 5


@pytest.fixture(scope="session")
def store(store_root):
    return Store(store_root)


def test_artifacts_list_what_the_folders_hold(store, store_root):
    root = Path(store_root)
    found = store.artifacts()
    for artifact in ("tracks", "risk", "windows"):
        datasets = sorted(
            d.name for d in (root / artifact).iterdir() if d.is_dir() and any(d.glob("*.parquet"))
        )
        assert sorted(found[artifact]) == datasets
        for ds in datasets:
            assert found[artifact][ds] == sorted((root / artifact / ds).glob("*.parquet"))
    assert found["intentions"] == sorted(p.stem for p in (root / "intentions").glob("*.parquet"))
    runs = root / "runs"
    assert found["runs"] == (sorted(d.name for d in runs.iterdir() if d.is_dir()) if runs.is_dir() else [])
    assert "highD" in found["windows"]


def test_windows_are_shaped_from_their_metadata_and_equal_the_files(store):
    path = store.files("windows", ["highD"])[0]
    schema = pq.read_schema(path)
    n = schema.field("nbr_ids").type.list_size
    expected = {
        "ego_hist": (HISTORY, FEATURES),
        "nbr_hist": (n, HISTORY, FEATURES),
        "nbr_hist_mask": (n, HISTORY),
        "ego_future": (FUTURE, 4),
        "nbr_endpoints": (n, HORIZONS, 4),
        "widths": (n + 1,),
    }
    for column, shape in expected.items():
        assert tensor_shape(schema.field(column)) == shape, column
    assert store.features("ego_future") == ["x", "y", "vx", "vy"]
    assert store.features("ego_hist")[:4] == ["x", "y", "vx", "vy"]

    # The loader's arrays against pyarrow's flat lists, indexed by hand (row-major).
    w = next(iter_row_groups(path))
    table = pq.ParquetFile(path).read_row_group(0)
    flat_hist = table.column("ego_hist").to_pylist()
    flat_nbr = table.column("nbr_hist").to_pylist()
    flat_future = table.column("ego_future").to_pylist()
    rows = table.num_rows
    assert w["ego_hist"].shape == (rows, HISTORY, FEATURES)
    assert w["nbr_hist"].shape == (rows, n, HISTORY, FEATURES)
    for r in range(0, rows, max(1, rows // 7)):
        for h, f in [(0, 0), (7, 3), (15, 20), (15, 2)]:
            assert w["ego_hist"][r, h, f] == np.float32(flat_hist[r][h * FEATURES + f])
        for j, h, f in [(0, 15, 1), (n - 1, 3, 2)]:
            assert w["nbr_hist"][r, j, h, f] == np.float32(flat_nbr[r][(j * HISTORY + h) * FEATURES + f])
        for s, c in [(0, 0), (24, 1), (12, 3)]:
            assert w["ego_future"][r, s, c] == np.float32(flat_future[r][s * 4 + c])
    assert list(w["recording"]) == table.column("recording").to_pylist()
    # A property of the data, not of the loader: the ego sits at the agent-frame origin at t0.
    assert np.all(w["ego_hist"][:, HISTORY - 1, :2] == 0)


def test_a_split_filter_keeps_exactly_that_split(store):
    counts = {}
    for path in store.files("windows"):
        splits = pq.read_table(path, columns=["split"]).column("split")
        for split in ("train", "val", "test"):
            counts[split] = counts.get(split, 0) + pc.sum(pc.equal(splits, split)).as_py()
    assert counts["train"] > 0
    total = 0
    for split in ("train", "val", "test"):
        w = store.windows(split=split, columns=["split", "ego_future", "t0_frame"])
        got = len(w["t0_frame"]) if w else 0
        assert got == counts[split], split
        if got:
            assert set(w["split"]) == {split}
            assert w["ego_future"].shape == (got, FUTURE, 4)
        total += got
    everything = store.windows(columns=["t0_frame"])
    assert len(everything["t0_frame"]) == total
    # Streaming by row group gives the same windows in the same order.
    parts = list(store.iter_windows(split="train", columns=["ego_hist"]))
    assert np.array_equal(np.concatenate([p["ego_hist"] for p in parts]), store.windows(split="train", columns=["ego_hist"])["ego_hist"])


def test_intentions_and_runs_read_back(store, store_root):
    name = store.intentions_names()[0]
    it = store.intentions(name)
    path = Path(store_root) / "intentions" / f"{name}.parquet"
    table = pq.read_table(path)
    j = table.num_rows
    assert it["endpoints"].shape == (j, HORIZONS, 4)
    assert it["path"].shape == (j, FUTURE, 2)
    flat = table.column("path").to_pylist()
    assert it["path"][j - 1, 24, 1] == np.float32(flat[j - 1][24 * 2 + 1])
    meta = file_metadata(path)
    assert meta["rhp.schema"] == "intentions/1"
    assert json.loads(meta["rhp.config"])["config"]["k"] == j
    for run in store.runs():
        config = store.run_config(run)
        assert config == json.loads((Path(store_root) / "runs" / run / "config.json").read_text())


def test_errors_name_what_is_missing(store, store_root, tmp_path):
    with pytest.raises(StoreError, match="no such store"):
        Store(tmp_path / "nope")
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="is a file"):
        Store(tmp_path / "file")
    with pytest.raises(StoreError, match=r"no windows of `highd` \(the store has windows of: .*highD"):
        store.windows(datasets=["highd"])
    with pytest.raises(StoreError, match="no column `nope`"):
        store.windows(columns=["nope"])
    with pytest.raises(StoreError, match="no such intentions"):
        store.intentions("nope")
    tracks = store.files("tracks", ["highD"])[0]
    with pytest.raises(StoreError, match="holds `tracks/1`, not `windows`"):
        next(iter_row_groups(tracks, artifact="windows"))
