#!/usr/bin/env python3
"""Checks that two stores hold the same `risk` and `windows` values, file by file.

    compare_stores.py STORE_A STORE_B [--dataset highD]

Every column of every file is compared exactly (floats bit for bit, nulls in the same places),
with the same Arrow types and column order; the files' bytes (encodings, page layout) may
differ. Prints one line per file and exits 1 on the first difference found in each file.
"""
import argparse
import glob
import os
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def same_column(a, b):
    """Exact equality of two chunked arrays: type, nulls, and values (floats bit for bit)."""
    if a.type != b.type:
        return f"type {a.type} vs {b.type}"
    a, b = a.combine_chunks(), b.combine_chunks()
    if pa.types.is_fixed_size_list(a.type) or pa.types.is_list(a.type):
        if not np.array_equal(np.asarray(a.is_null()), np.asarray(b.is_null())):
            return "list nulls differ"
        return same_column(pa.chunked_array([a.flatten()]), pa.chunked_array([b.flatten()]))
    if not a.equals(b):
        if pa.types.is_floating(a.type):
            x = a.to_numpy(zero_copy_only=False)
            y = b.to_numpy(zero_copy_only=False)
            bits = {4: np.uint32, 8: np.uint64}[x.dtype.itemsize]
            if np.array_equal(x.view(bits), y.view(bits)):
                return None
            bad = np.flatnonzero(x.view(bits) != y.view(bits))
            return f"{bad.size} values differ, first at {bad[0]}: {x[bad[0]]!r} vs {y[bad[0]]!r}"
        return "values differ"
    return None


def main():
    p = argparse.ArgumentParser()
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--dataset", default="highD")
    args = p.parse_args()
    bad = 0
    total = {"risk": 0, "windows": 0}
    for stage in ["risk", "windows"]:
        files_a = sorted(glob.glob(os.path.join(args.a, stage, args.dataset, "*.parquet")))
        names_b = sorted(os.path.basename(f) for f in
                         glob.glob(os.path.join(args.b, stage, args.dataset, "*.parquet")))
        if [os.path.basename(f) for f in files_a] != names_b:
            print(f"{stage}: different files: {len(files_a)} vs {len(names_b)}")
            bad += 1
            continue
        for fa in files_a:
            fb = os.path.join(args.b, stage, args.dataset, os.path.basename(fa))
            ta, tb = pq.read_table(fa), pq.read_table(fb)
            if ta.schema.names != tb.schema.names or ta.num_rows != tb.num_rows:
                print(f"{fb}: columns or rows differ ({ta.num_rows} vs {tb.num_rows})")
                bad += 1
                continue
            for name in ta.schema.names:
                why = same_column(ta[name], tb[name])
                if why:
                    print(f"{fb}: column `{name}`: {why}")
                    bad += 1
                    break
            total[stage] += ta.num_rows
            sizes = os.path.getsize(fa), os.path.getsize(fb)
            print(f"{stage}/{os.path.basename(fa)}: {ta.num_rows} rows identical; "
                  f"{sizes[0]} vs {sizes[1]} bytes")
    print(f"compared {total['risk']} risk rows and {total['windows']} windows: "
          f"{'identical' if bad == 0 else f'{bad} files differ'}")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
