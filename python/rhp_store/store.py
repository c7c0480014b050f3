"""An RHP store on disk: its artifacts, and its Parquet files read into NumPy arrays.

The layout is the one `rhp_schemas::store::Store` defines (README, "The store"):

    tracks/<dataset>/<recording>.parquet    risk/<dataset>/<recording>.parquet
    windows/<dataset>/<recording>.parquet   intentions/<name>.parquet
    runs/<run>/config.json, train_log.parquet, ...
    eval/<run>/<split>/{predictions,metrics,summary}.parquet

Tensor columns are fixed-size lists of f32 (row-major); their shape is in the Arrow field
metadata under ``rhp.shape`` (``"16,21"``) and the names along their last axis under
``rhp.features``. They come back as arrays of shape ``(rows, *shape)``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence, Union

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

#: Field-metadata key of a tensor column's shape (comma-separated, row-major).
SHAPE_KEY = b"rhp.shape"
#: Field-metadata key of the names along a tensor column's last axis (comma-separated).
FEATURES_KEY = b"rhp.features"
#: File-metadata key of the artifact a file holds (``windows/1``).
SCHEMA_KEY = b"rhp.schema"
#: File-metadata key of the configuration that made a file (JSON).
CONFIG_KEY = b"rhp.config"

#: The folders of the per-dataset artifacts.
DATASET_ARTIFACTS = ("tracks", "risk", "windows")

PathLike = Union[str, "os.PathLike[str]"]


class StoreError(Exception):
    """A store, an artifact or a column that is not what the loader needs (the message names
    the path)."""


def tensor_shape(field: pa.Field) -> Optional[tuple]:
    """The per-row shape of a tensor column from its ``rhp.shape`` metadata (``None`` for a
    column without one)."""
    meta = field.metadata or {}
    if SHAPE_KEY not in meta:
        return None
    text = meta[SHAPE_KEY].decode()
    try:
        shape = tuple(int(s) for s in text.split(","))
    except ValueError:
        raise StoreError(f"column `{field.name}`: bad rhp.shape `{text}`") from None
    size = getattr(field.type, "list_size", None)
    if size is not None and int(np.prod(shape)) != size:
        raise StoreError(
            f"column `{field.name}`: rhp.shape {text} has {int(np.prod(shape))} values, "
            f"its lists {size}"
        )
    return shape


def tensor_features(field: pa.Field) -> List[str]:
    """The names along a tensor column's last axis (``rhp.features``; empty without)."""
    meta = field.metadata or {}
    text = meta.get(FEATURES_KEY, b"").decode()
    return text.split(",") if text else []


def column_to_numpy(column: Union[pa.Array, pa.ChunkedArray], field: pa.Field) -> np.ndarray:
    """One column as a NumPy array: a tensor column shaped ``(rows, *rhp.shape)`` (null rows
    NaN), any other column as its values (strings as an object array)."""
    array = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    shape = tensor_shape(field)
    if shape is None or not pa.types.is_fixed_size_list(array.type):
        return array.to_numpy(zero_copy_only=False)
    size = array.type.list_size
    # `.values` ignores the array's offset: slice it to this array's rows.
    values = array.values.slice(array.offset * size, len(array) * size)
    flat = values.to_numpy(zero_copy_only=False)
    out = flat.reshape((len(array),) + shape)
    if array.null_count:
        out = out.astype(np.float64 if out.dtype == np.float64 else np.float32, copy=True)
        out[~np.asarray(array.is_valid())] = np.nan
    return out


def table_to_numpy(table: pa.Table) -> Dict[str, np.ndarray]:
    """Every column of a table as NumPy ([`column_to_numpy`])."""
    return {
        name: column_to_numpy(table.column(name), table.schema.field(name))
        for name in table.column_names
    }


def file_metadata(path: PathLike) -> Dict[str, str]:
    """A Parquet file's key-value metadata (``rhp.schema``, ``rhp.config``, ...), decoded."""
    meta = pq.ParquetFile(path).metadata.metadata or {}
    return {k.decode(): v.decode() for k, v in meta.items()}


class Store:
    """An RHP store folder.

    >>> store = Store("demo-store")                                   # doctest: +SKIP
    >>> w = store.windows(datasets=["highD"], split="train")          # doctest: +SKIP
    >>> w["ego_hist"].shape                                           # doctest: +SKIP
    (2010, 16, 21)
    """

    def __init__(self, root: PathLike):
        # Absolute, so that the store's own paths (``self.root / ...``) and a path relative to
        # the store given to ``read`` are never joined twice.
        self.root = Path(root).absolute()
        if not self.root.exists():
            raise StoreError(
                f"{self.root}: no such store (rhp-ingest highd --raw RAW --store {self.root} makes one)"
            )
        if not self.root.is_dir():
            raise StoreError(f"{self.root}: the store is a file, not a folder")

    def __repr__(self) -> str:
        return f"Store({str(self.root)!r})"

    # -- what the store holds ------------------------------------------------------------

    def datasets(self, artifact: str = "windows") -> List[str]:
        """The datasets with files of a per-dataset artifact (``tracks``, ``risk``,
        ``windows``), sorted."""
        if artifact not in DATASET_ARTIFACTS:
            raise StoreError(f"`{artifact}` is not one of {', '.join(DATASET_ARTIFACTS)}")
        folder = self.root / artifact
        if not folder.is_dir():
            return []
        return sorted(d.name for d in folder.iterdir() if d.is_dir() and _parquet_in(d))

    def files(self, artifact: str, datasets: Optional[Sequence[str]] = None) -> List[Path]:
        """The Parquet files of a per-dataset artifact, sorted by dataset (as given, or every
        dataset's) and name. An unknown dataset is an error listing those there are."""
        have = self.datasets(artifact)
        wanted = list(datasets) if datasets is not None else have
        out: List[Path] = []
        for ds in wanted:
            if ds not in have:
                raise StoreError(
                    f"{self.root / artifact / ds}: no {artifact} of `{ds}` "
                    f"(the store has {artifact} of: {', '.join(have) or 'none'})"
                )
            out.extend(_parquet_in(self.root / artifact / ds))
        return out

    def intentions_names(self) -> List[str]:
        """The intentions files' names (``highD-k100``), sorted."""
        return [p.stem for p in _parquet_in(self.root / "intentions")]

    def runs(self) -> List[str]:
        """The training runs' names, sorted."""
        folder = self.root / "runs"
        if not folder.is_dir():
            return []
        return sorted(
            d.name for d in folder.iterdir() if d.is_dir() and not d.name.startswith((".", "_"))
        )

    def evaluations(self) -> Dict[str, List[str]]:
        """The evaluated splits of each run (``{"rhp-highd": ["test"]}``)."""
        folder = self.root / "eval"
        out: Dict[str, List[str]] = {}
        if folder.is_dir():
            for run in sorted(d for d in folder.iterdir() if d.is_dir()):
                splits = sorted(s.name for s in run.iterdir() if (s / "summary.parquet").is_file())
                if splits:
                    out[run.name] = splits
        return out

    def artifacts(self) -> Dict[str, object]:
        """Everything the store holds: ``tracks``, ``risk`` and ``windows`` (dataset -> files),
        ``intentions`` and ``runs`` (names) and ``eval`` (run -> splits)."""
        out: Dict[str, object] = {
            a: {ds: self.files(a, [ds]) for ds in self.datasets(a)} for a in DATASET_ARTIFACTS
        }
        out["intentions"] = self.intentions_names()
        out["runs"] = self.runs()
        out["eval"] = self.evaluations()
        return out

    # -- reading -------------------------------------------------------------------------

    def schema(self, artifact: str = "windows", dataset: Optional[str] = None) -> pa.Schema:
        """The Arrow schema (with the field metadata) of the first file of an artifact."""
        files = self.files(artifact, [dataset] if dataset else None)
        if not files:
            raise StoreError(f"{self.root / artifact}: no files")
        return pq.read_schema(files[0])

    def shape(self, column: str, artifact: str = "windows") -> Optional[tuple]:
        """The per-row shape of a tensor column (``rhp.shape``)."""
        return tensor_shape(self.schema(artifact).field(column))

    def features(self, column: str, artifact: str = "windows") -> List[str]:
        """The names along a tensor column's last axis (``rhp.features``)."""
        return tensor_features(self.schema(artifact).field(column))

    def windows(
        self,
        datasets: Optional[Sequence[str]] = None,
        split: Optional[str] = None,
        columns: Optional[Sequence[str]] = None,
    ) -> Dict[str, np.ndarray]:
        """The windows of `datasets` (default: all) in one split (default: every split), as
        NumPy arrays by column: tensors shaped ``(windows, *rhp.shape)``, the keys and labels
        one value per window. `columns` selects columns (default: all)."""
        parts = list(self.iter_windows(datasets, split, columns))
        if not parts:
            return {}
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def iter_windows(
        self,
        datasets: Optional[Sequence[str]] = None,
        split: Optional[str] = None,
        columns: Optional[Sequence[str]] = None,
    ) -> Iterator[Dict[str, np.ndarray]]:
        """[`windows`], one row group at a time (memory: one row group, whatever the store's
        size); row groups without a window of `split` are skipped."""
        for path in self.files("windows", datasets):
            yield from iter_row_groups(path, split=split, columns=columns, artifact="windows")

    def read(self, path: PathLike, columns: Optional[Sequence[str]] = None) -> Dict[str, np.ndarray]:
        """Any Parquet file of the store (a path relative to the store or absolute) as NumPy
        arrays by column, tensors shaped."""
        path = Path(path)
        if not path.is_absolute():
            path = self.root / path
        return table_to_numpy(pq.read_table(path, columns=list(columns) if columns else None))

    def intentions(self, name: str) -> Dict[str, np.ndarray]:
        """Intentions ``name`` (``intentions/<name>.parquet``): ``endpoints`` ``(J, 5, 4)``,
        ``path`` ``(J, 25, 2)`` and the per-intention columns."""
        path = self.root / "intentions" / f"{name}.parquet"
        if not path.is_file():
            raise StoreError(
                f"{path}: no such intentions (the store has: {', '.join(self.intentions_names()) or 'none'})"
            )
        return self.read(path)

    def run_config(self, run: str) -> dict:
        """A run's ``config.json``."""
        path = self.root / "runs" / run / "config.json"
        if not path.is_file():
            raise StoreError(f"{path}: no such run (the store has: {', '.join(self.runs()) or 'none'})")
        return json.loads(path.read_text())

    def torch_dataset(self, split: Optional[str] = "train", **kwargs):
        """A PyTorch ``IterableDataset`` over the windows (``rhp_store.torch.WindowsDataset``;
        needs torch)."""
        from .torch import WindowsDataset

        return WindowsDataset(self, split=split, **kwargs)


def iter_row_groups(
    path: PathLike,
    split: Optional[str] = None,
    columns: Optional[Sequence[str]] = None,
    artifact: Optional[str] = None,
    row_groups: Optional[Sequence[int]] = None,
) -> Iterator[Dict[str, np.ndarray]]:
    """The row groups of one Parquet file as NumPy arrays by column (tensors shaped), only the
    rows of `split` where given (the file's ``split`` column). With `artifact`, the file's
    ``rhp.schema`` must name it (``windows/1`` for ``windows``)."""
    pf = pq.ParquetFile(path)
    if artifact is not None:
        tag = (pf.metadata.metadata or {}).get(SCHEMA_KEY, b"").decode()
        if tag.split("/")[0] != artifact:
            raise StoreError(
                f"{path}: holds `{tag or 'no rhp.schema'}`, not `{artifact}`"
                + (" (the keys layout: rhp-features --layout dense writes the tensors)" if tag.startswith("windows_keys") else "")
            )
    names = pf.schema_arrow.names
    wanted = list(columns) if columns is not None else names
    missing = [c for c in wanted if c not in names]
    if missing:
        raise StoreError(f"{path}: no column {', '.join(f'`{c}`' for c in missing)}")
    read = list(dict.fromkeys(wanted + (["split"] if split is not None else [])))
    groups = range(pf.num_row_groups) if row_groups is None else row_groups
    for g in groups:
        table = pf.read_row_group(g, columns=read)
        if split is not None:
            table = table.filter(pc.equal(table.column("split"), split))
            if table.num_rows == 0:
                continue
            if "split" not in wanted:
                table = table.select([c for c in table.column_names if c != "split"])
        yield table_to_numpy(table)


def _parquet_in(folder: Path) -> List[Path]:
    if not folder.is_dir():
        return []
    return sorted(
        p
        for p in folder.iterdir()
        if p.is_file() and p.suffix == ".parquet" and not p.name.startswith((".", "_"))
    )
