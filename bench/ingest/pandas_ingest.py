"""The highD ingest of `rhp-ingest highd` written with pandas, for the benchmark.

Same work: read the three CSVs of every recording with explicit dtypes, check the header,
centre the boxes, convert to the road frame, decimate 25 -> 5 Hz on the frame clock, and write
one zstd Parquet file per recording. One process, as a pandas user would write it.

    python3 pandas_ingest.py RAW_DIR OUT_DIR [--hz 5]
"""
import argparse
import glob
import json
import os
import time

import numpy as np
import pandas as pd

TRACKS_DTYPES = {
    "frame": "int64", "id": "int64", "x": "float64", "y": "float64", "width": "float64",
    "height": "float64", "xVelocity": "float64", "yVelocity": "float64",
    "xAcceleration": "float64", "yAcceleration": "float64", "frontSightDistance": "float64",
    "backSightDistance": "float64", "dhw": "float64", "thw": "float64", "ttc": "float64",
    "precedingXVelocity": "float64", "precedingId": "int64", "followingId": "int64",
    "leftPrecedingId": "int64", "leftAlongsideId": "int64", "leftFollowingId": "int64",
    "rightPrecedingId": "int64", "rightAlongsideId": "int64", "rightFollowingId": "int64",
    "laneId": "int64",
}
NEIGHBOURS = ["precedingId", "followingId", "leftPrecedingId", "leftAlongsideId",
              "leftFollowingId", "rightPrecedingId", "rightAlongsideId", "rightFollowingId"]
OUT_NEIGHBOURS = ["preceding_id", "following_id", "left_preceding_id", "left_alongside_id",
                  "left_following_id", "right_preceding_id", "right_alongside_id",
                  "right_following_id"]


def ingest(raw, rid, out, hz):
    rec = pd.read_csv(os.path.join(raw, f"{rid}_recordingMeta.csv"))
    meta = pd.read_csv(os.path.join(raw, f"{rid}_tracksMeta.csv"))
    path = os.path.join(raw, f"{rid}_tracks.csv")
    with open(path) as f:
        header = f.readline().strip().split(",")
    if header != list(TRACKS_DTYPES):
        raise ValueError(f"{path}: wrong header")
    tracks = pd.read_csv(path, dtype=TRACKS_DTYPES)
    rate = int(rec["frameRate"].iloc[0])
    stride = rate // hz
    tracks = tracks.sort_values(["id", "frame"], kind="stable")
    # The same per-vehicle checks: contiguous frames and numFrames.
    counts = tracks.groupby("id").size()
    if not counts.reindex(meta["id"]).fillna(0).astype(int).equals(meta.set_index("id")["numFrames"]):
        raise ValueError(f"{path}: numFrames disagrees")
    step = tracks.groupby("id")["frame"].diff().fillna(1)
    if (step != 1).any():
        raise ValueError(f"{path}: gap or duplicate")
    tracks = tracks[(tracks["frame"] - 1) % stride == 0]
    m = meta.set_index("id")
    direction = tracks["id"].map(m["drivingDirection"]).to_numpy()
    sx = np.where(direction == 2, 1.0, -1.0)
    sy = -sx
    xc = tracks["x"].to_numpy() + tracks["width"].to_numpy() / 2
    yc = tracks["y"].to_numpy() + tracks["height"].to_numpy() / 2
    vx = sx * tracks["xVelocity"].to_numpy()
    vy = sy * tracks["yVelocity"].to_numpy()
    out_df = pd.DataFrame({
        "dataset": "highD", "recording": rid, "agent_id": tracks["id"].to_numpy(),
        "is_ego": False, "frame": tracks["frame"].to_numpy(),
        "t": (tracks["frame"].to_numpy() - 1) / rate, "road": direction.astype("int32"),
        "x": sx * xc, "y": sy * yc, "vx": vx, "vy": vy,
        "ax": sx * tracks["xAcceleration"].to_numpy(), "ay": sy * tracks["yAcceleration"].to_numpy(),
        "heading": np.where(np.hypot(vx, vy) > 0.1, np.arctan2(vy, vx), 0.0),
        "length": tracks["width"].to_numpy(), "width": tracks["height"].to_numpy(),
        "class": tracks["id"].map(m["class"].str.lower()).to_numpy(),
        "lane_id": tracks["laneId"].to_numpy().astype("int32"),
    })
    for src, dst in zip(NEIGHBOURS, OUT_NEIGHBOURS):
        out_df[dst] = tracks[src].replace(0, pd.NA).astype("Int64").to_numpy()
    out_df["in_event"] = pd.array([pd.NA] * len(out_df), dtype="boolean")
    out_df["length_is_default"] = False
    out_df.to_parquet(os.path.join(out, f"{rid}.parquet"), compression="zstd", index=False)
    return len(tracks)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("raw")
    p.add_argument("out")
    p.add_argument("--hz", type=int, default=5)
    a = p.parse_args()
    os.makedirs(a.out, exist_ok=True)
    ids = sorted(os.path.basename(f)[:-len("_tracks.csv")] for f in glob.glob(os.path.join(a.raw, "*_tracks.csv")))
    start = time.time()
    rows = sum(ingest(a.raw, rid, a.out, a.hz) for rid in ids)
    print(json.dumps({"recordings": len(ids), "rows_out": rows, "seconds": round(time.time() - start, 3)}))


if __name__ == "__main__":
    main()
