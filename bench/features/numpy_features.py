#!/usr/bin/env python3
"""A numpy / pandas implementation of what `rhp-features` computes, for the benchmark:
the per-step risk of every agent (subjective and objective fields with the METHOD.md default
parameters, front / rear / left / right components, the most critical neighbour, the earliest
collision course) and the training windows (16-step history, 25-step future, the N nearest
neighbours at t0 with their histories and horizon-end states, masks, labels), written as
Parquet like the Rust stage.

    numpy_features.py TRACKS_DIR OUT_DIR [--neighbours 8] [--radius 60] [--stride 1] [--check RISK_DIR]

With --check, the per-step risk is compared with the `risk` files of `rhp-features` in RISK_DIR
and the number of windows with its `windows` files (RISK_DIR/../../windows/highD).
"""
import argparse
import glob
import os
import sys
import time

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

GX = [1.2925, 1.0621, -3.7051e-2, 5.1053e-4]
BX = [3.2589, 9.6673e-3, -1.4834e-3, 2.2214e-5]
GY, BY, T_STAR, BT, BP, D_FACTOR, V_MAX = 1.4310, 4.9956, 7.5, 2.0, 10.0, 0.5, 70.0
H, F, HORIZONS = 16, 25, [5, 10, 15, 20, 25]
TCA_CAP, DCA_CAP = 20.0, 100.0
CLASS = {"car": 0.0, "truck": 1.0, "vehicle": 2.0}


def poly(c, v):
    v = np.clip(v, 0.0, V_MAX)
    return ((c[3] * v + c[2]) * v + c[1]) * v + c[0]


def step_risk(df, radius):
    """Risk columns for every row of df (numpy arrays in df's row order)."""
    n = len(df)
    out = {k: np.zeros(n) for k in ["rs_total", "rs_front", "rs_rear", "rs_left", "rs_right",
                                    "ro_total", "ro_front", "ro_rear", "ro_left", "ro_right"]}
    out["tca_s"] = np.full(n, np.nan)
    out["dca_m"] = np.full(n, np.nan)
    out["collision_tca_s"] = np.full(n, np.nan)
    out["critical_id"] = np.full(n, -1, dtype=np.int64)
    out["num_in_radius"] = np.zeros(n, dtype=np.int32)
    cols = {c: df[c].to_numpy() for c in ["x", "y", "vx", "vy", "heading", "width", "agent_id"]}
    for _, idx in df.groupby(["recording", "road", "frame"], sort=False).indices.items():
        x, y, vx, vy = (cols[c][idx] for c in ["x", "y", "vx", "vy"])
        h, w, ids = cols["heading"][idx], cols["width"][idx], cols["agent_id"][idx]
        ddx = x[:, None] - x[None, :]
        ddy = y[:, None] - y[None, :]
        within = np.hypot(ddx, ddy) <= radius
        np.fill_diagonal(within, False)
        c, s = np.cos(h)[:, None], np.sin(h)[:, None]
        dx = c * ddx + s * ddy
        dy = -s * ddx + c * ddy
        speed = np.hypot(vx, vy)
        gx, bx = poly(GX, speed)[:, None], poly(BX, speed)[:, None]
        rs = np.exp(-np.abs(dx / gx) ** bx - np.abs(dy / GY) ** BY) * within
        wx = vx[:, None] - vx[None, :]
        wy = vy[:, None] - vy[None, :]
        w2 = wx * wx + wy * wy
        moving = w2 >= 1e-6
        with np.errstate(divide="ignore", invalid="ignore"):
            tm = np.where(moving, -(ddx * wx + ddy * wy) / w2, np.nan)
            dm = np.where(moving, np.abs(ddx * wy - ddy * wx) / np.sqrt(w2), np.nan)
            dstar = D_FACTOR * (w[:, None] + w[None, :])
            approaching = moving & (tm >= 0) & within
            logro = np.where(approaching, -(dm / dstar) ** BP - (tm / T_STAR) ** BT, -np.inf)
            ro = np.where(approaching, np.exp(logro), 0.0)
            norm = np.hypot(dx, dy)
            ux = np.where(norm > 0, -dx / norm, 0.0)
            uy = np.where(norm > 0, -dy / norm, 0.0)
        for name, r in [("rs", rs), ("ro", ro)]:
            out[f"{name}_total"][idx] = r.sum(1)
            out[f"{name}_front"][idx] = (r * np.maximum(ux, 0)).sum(1)
            out[f"{name}_rear"][idx] = (r * np.maximum(-ux, 0)).sum(1)
            out[f"{name}_left"][idx] = (r * np.maximum(uy, 0)).sum(1)
            out[f"{name}_right"][idx] = (r * np.maximum(-uy, 0)).sum(1)
        best = np.argmax(logro, axis=1)
        has = np.isfinite(logro[np.arange(len(idx)), best])
        rows = np.arange(len(idx))
        out["tca_s"][idx] = np.where(has, tm[rows, best], np.nan)
        out["dca_m"][idx] = np.where(has, dm[rows, best], np.nan)
        out["critical_id"][idx] = np.where(has, ids[best], -1)
        coll = np.where(approaching & (dm <= dstar), tm, np.inf).min(1)
        out["collision_tca_s"][idx] = np.where(np.isfinite(coll), coll, np.nan)
        out["num_in_radius"][idx] = within.sum(1)
    return out


def windows(df, risk, n_nbr, radius, stride):
    """The windows of one tracks file as a dict of numpy arrays."""
    df = df.reset_index(drop=True)
    feats = np.zeros((len(df), 21))
    for k, c in enumerate(["x", "y", "vx", "vy", "ax", "ay"]):
        feats[:, k] = df[c].to_numpy()
    for k, c in enumerate(["rs_total", "rs_front", "rs_rear", "rs_left", "rs_right",
                           "ro_total", "ro_front", "ro_rear", "ro_left", "ro_right"]):
        feats[:, 6 + k] = risk[c]
    feats[:, 16] = np.where(np.isnan(risk["tca_s"]), TCA_CAP, np.clip(risk["tca_s"], 0, TCA_CAP))
    feats[:, 17] = np.where(np.isnan(risk["dca_m"]), DCA_CAP, np.clip(risk["dca_m"], 0, DCA_CAP))
    feats[:, 18] = df["class"].map(CLASS).to_numpy()
    feats[:, 19] = df["lane_id"].fillna(-1).to_numpy()
    feats[:, 20] = 1.0
    frames = df["frame"].to_numpy()
    ids = df["agent_id"].to_numpy()
    x, y = df["x"].to_numpy(), df["y"].to_numpy()
    road = df["road"].to_numpy()
    step = int(df.sort_values(["agent_id", "frame"]).groupby("agent_id")["frame"].diff().min())
    f_min = frames.min()
    row_of = {(a, f): r for r, (a, f) in enumerate(zip(ids, frames))}
    groups = df.groupby(["road", "frame"]).indices
    max_id = ids.max()
    ctca = risk["collision_tca_s"]
    out = {k: [] for k in ["ego_id", "t0_frame", "split", "c5", "c10", "num_neighbours",
                           "ego_hist", "nbr_hist", "nbr_hist_mask", "ego_future",
                           "nbr_endpoints", "nbr_endpoints_mask"]}

    def rotate(block, ox, oy, c, s):
        b = block.copy()
        px, py = b[..., 0] - ox, b[..., 1] - oy
        b[..., 0], b[..., 1] = c * px + s * py, -s * px + c * py
        for a in (2, 4):
            vx, vy = b[..., a].copy(), b[..., a + 1].copy()
            b[..., a], b[..., a + 1] = c * vx + s * vy, -s * vx + c * vy
        return b

    for agent, rows in df.groupby(["recording", "agent_id"]).indices.items():
        agent = agent[1]
        order = np.argsort(frames[rows])
        rows = rows[order]
        fr = frames[rows]
        for k in range(H - 1, len(rows) - F):
            f0 = fr[k]
            if fr[k + F] - fr[k + 1 - H] != (H - 1 + F) * step:
                continue
            if ((f0 - f_min) // step) % stride:
                continue
            r0 = rows[k]
            ox, oy, hd = x[r0], y[r0], df.at[r0, "heading"]
            c, s = np.cos(hd), np.sin(hd)
            out["ego_hist"].append(rotate(feats[rows[k + 1 - H:k + 1]], ox, oy, c, s))
            out["ego_future"].append(rotate(feats[rows[k + 1:k + 1 + F]], ox, oy, c, s)[:, :4])
            g = groups[(road[r0], f0)]
            d = np.hypot(x[g] - ox, y[g] - oy)
            keep = (d <= radius) & (g != r0)
            g, d = g[keep], d[keep]
            nb = g[np.lexsort((ids[g], d))][:n_nbr]
            nh = np.zeros((n_nbr, H, 21))
            nm = np.zeros((n_nbr, H))
            ne = np.zeros((n_nbr, 5, 4))
            nem = np.zeros((n_nbr, 5))
            for slot, j in enumerate(nb):
                for t in range(H):
                    rj = row_of.get((ids[j], f0 - (H - 1 - t) * step))
                    if rj is not None:
                        nh[slot, t] = feats[rj]
                        nm[slot, t] = 1
                for q, hz in enumerate(HORIZONS):
                    rj = row_of.get((ids[j], f0 + hz * step))
                    if rj is not None:
                        ne[slot, q] = feats[rj, :4]
                        nem[slot, q] = 1
            nh = np.where(nm[..., None] > 0, rotate(nh, ox, oy, c, s), 0.0)
            ne = np.where(nem[..., None] > 0, rotate(np.concatenate([ne, np.zeros_like(ne[..., :2])], -1), ox, oy, c, s)[..., :4], 0.0)
            out["nbr_hist"].append(nh)
            out["nbr_hist_mask"].append(nm)
            out["nbr_endpoints"].append(ne)
            out["nbr_endpoints_mask"].append(nem)
            out["ego_id"].append(agent)
            out["t0_frame"].append(f0)
            out["split"].append("train" if agent <= 0.7 * max_id else "val" if agent <= 0.8 * max_id else "test")
            out["c5"].append(bool(ctca[r0] <= 5.0))
            out["c10"].append(bool(ctca[r0] <= 10.0))
            out["num_neighbours"].append(len(nb))
    return out


def write(out, path):
    cols = {}
    for k, v in out.items():
        a = np.asarray(v)
        if a.ndim > 1:
            flat = a.reshape(len(a), -1).astype(np.float32)
            cols[k] = pa.FixedSizeListArray.from_arrays(pa.array(flat.ravel()), flat.shape[1])
        else:
            cols[k] = pa.array(a)
    pq.write_table(pa.table(cols), path, compression="zstd", compression_level=1, row_group_size=2048)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("tracks_dir")
    ap.add_argument("out_dir")
    ap.add_argument("--neighbours", type=int, default=8)
    ap.add_argument("--radius", type=float, default=60.0)
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--check")
    a = ap.parse_args()
    os.makedirs(a.out_dir, exist_ok=True)
    total = 0
    worst = 0.0
    check_s = 0.0  # time spent on --check, not part of the implementation's work
    t0 = time.time()
    for path in sorted(glob.glob(os.path.join(a.tracks_dir, "*.parquet"))):
        df = pq.read_table(path).to_pandas()
        risk = step_risk(df, a.radius)
        rdf = df.copy()
        for k, v in risk.items():
            rdf[k] = v
        name = os.path.basename(path)
        rdf.to_parquet(os.path.join(a.out_dir, "risk_" + name), compression="zstd")
        w = windows(df, risk, a.neighbours, a.radius, a.stride)
        write(w, os.path.join(a.out_dir, "windows_" + name))
        total += len(w["ego_id"])
        if a.check:
            tc = time.time()
            ref = pq.read_table(os.path.join(a.check, name)).to_pandas()
            key = ["agent_id", "frame"]
            m = rdf.merge(ref, on=key, suffixes=("", "_rust"))
            for c in ["rs_total", "ro_total", "rs_front", "ro_left"]:
                worst = max(worst, float(np.max(np.abs(m[c] - m[c + "_rust"]) / (1 + np.abs(m[c + "_rust"])))))
            rust_w = pq.ParquetFile(os.path.join(a.check, "..", "..", "windows", "highD", name)).metadata.num_rows
            if rust_w != len(w["ego_id"]):
                print(f"{name}: {len(w['ego_id'])} windows here, {rust_w} from rhp-features", file=sys.stderr)
                sys.exit(1)
            check_s += time.time() - tc
    secs = time.time() - t0 - check_s
    print(f"{total} windows in {secs:.1f} s", file=sys.stderr)
    print(f"check took {check_s:.3f} s", file=sys.stderr)
    if a.check:
        print(f"max relative difference of the per-step risk vs rhp-features: {worst:.2e}", file=sys.stderr)
    print(total)


if __name__ == "__main__":
    main()
