"""The store the tests read: `RHP_STORE` (one made by the project, e.g. the demo's
`target/ci-demo/store`), else a tiny one made here with the project's binaries from `RHP_BIN`
(default: the workspace's `target/debug`, or `$CARGO_TARGET_DIR/debug`)."""

import os
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _bin_dir():
    if os.environ.get("RHP_BIN"):
        return Path(os.environ["RHP_BIN"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    return target / "debug"


@pytest.fixture(scope="session")
def store_root(tmp_path_factory):
    if os.environ.get("RHP_STORE"):
        # As the Store holds it (absolute), so that listed paths compare equal.
        root = Path(os.environ["RHP_STORE"]).absolute()
        assert root.is_dir(), f"RHP_STORE={root} is not a folder"
        return root
    bins = _bin_dir()
    if not (bins / "rhp-ingest").is_file():
        pytest.fail(
            f"no store to test on: set RHP_STORE to a store, or RHP_BIN to a folder with the "
            f"built binaries ({bins} has no rhp-ingest: cargo build --workspace --bins)"
        )
    work = tmp_path_factory.mktemp("rhp")
    raw, store = work / "raw", work / "store"

    def run(binary, *args):
        done = subprocess.run([str(bins / binary), *map(str, args)], capture_output=True, text=True)
        assert done.returncode == 0, f"{binary} {args}: {done.stderr}"

    run("rhp-ingest", "synth", "highd", "--out", raw / "highD", "--recordings", "2", "--minutes", "1", "--seed", "3")
    run("rhp-ingest", "synth", "shrp2", "--out", raw / "SHRP2", "--events", "12", "--seed", "3")
    run("rhp-ingest", "highd", "--raw", raw / "highD", "--store", store)
    run("rhp-ingest", "shrp2", "--raw", raw / "SHRP2", "--store", store)
    run("rhp-features", "--store", store, "--stride", "5")
    run("rhp-cluster", "--store", store, "--datasets", "highD", "--k", "5", "--seed", "1")
    return store
