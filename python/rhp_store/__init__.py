"""Read an RHP store (README, "The store") into NumPy arrays and PyTorch datasets.

>>> from rhp_store import Store                                       # doctest: +SKIP
>>> store = Store("demo-store")                                       # doctest: +SKIP
>>> store.artifacts()["runs"]                                         # doctest: +SKIP
['demo-a-highd', 'demo-rhp-highd']
>>> w = store.windows(datasets=["highD"], split="train")              # doctest: +SKIP
>>> w["ego_hist"].shape, store.features("ego_hist")[:4]               # doctest: +SKIP
((2010, 16, 21), ['x', 'y', 'vx', 'vy'])

The PyTorch dataset (``rhp_store.torch.WindowsDataset``, ``Store.torch_dataset``) needs torch;
everything else needs only NumPy and pyarrow.
"""

from .store import (
    CONFIG_KEY,
    FEATURES_KEY,
    SCHEMA_KEY,
    SHAPE_KEY,
    Store,
    StoreError,
    column_to_numpy,
    file_metadata,
    iter_row_groups,
    table_to_numpy,
    tensor_features,
    tensor_shape,
)

__all__ = [
    "CONFIG_KEY",
    "FEATURES_KEY",
    "SCHEMA_KEY",
    "SHAPE_KEY",
    "Store",
    "StoreError",
    "column_to_numpy",
    "file_metadata",
    "iter_row_groups",
    "table_to_numpy",
    "tensor_features",
    "tensor_shape",
]

__version__ = "0.1.0"
