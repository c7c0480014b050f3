#!/usr/bin/env python3
"""Ray: the shards as Ray tasks running the stage binaries, then the single-process steps.

    python3 pipelines/cluster/ray_pipeline.py --store /shared/store --raw /shared/raw \
        --bin /opt/rhp/bin --shards 32 --cpus-per-shard 4

Every node of the Ray cluster needs the repository's pipelines/, the binaries at --bin and the
shared store and raw folders at the same paths. Each task runs pipelines/cluster/shard.sh (the
ingest and features of its shard); a failed task is retried (the steps are incremental). The
k-means and training step runs as one more task once every shard succeeded (give it a GPU with
--gpus-for-train 1 and --train-args "--device cuda"). The settings of shard.sh and finish.sh
(HZ, FEATURES_ARGS, DATASET, K, SEED, RUN) are read from this driver's environment.
"""
import argparse
import os
import subprocess
import sys

import ray

HERE = os.path.dirname(os.path.abspath(__file__))
# The scripts' settings passed on from the driver: a task's environment is its worker's, which
# the node's raylet started, not the driver's.
PASSED_ON = ("HZ", "FEATURES_ARGS", "DATASET", "K", "SEED", "RUN")


def run_script(script, env_extra, args=()):
    env = dict(os.environ, **env_extra)
    done = subprocess.run([os.path.join(HERE, script), *map(str, args)], env=env)
    if done.returncode != 0:
        raise RuntimeError(f"{script} {' '.join(map(str, args))}: exit {done.returncode}")
    return done.returncode


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--store", required=True)
    p.add_argument("--raw", required=True)
    p.add_argument("--bin", default=os.path.join(HERE, "..", "..", "target", "release"))
    p.add_argument("--shards", type=int, default=8)
    p.add_argument("--cpus-per-shard", type=int, default=1)
    p.add_argument("--gpus-for-train", type=float, default=0)
    p.add_argument("--train-args", default="")
    p.add_argument("--address", default=None, help="Ray cluster address (default: local)")
    a = p.parse_args()
    ray.init(address=a.address)
    env = {"STORE": a.store, "RAW": a.raw, "BIN": os.path.abspath(a.bin),
           "THREADS": str(a.cpus_per_shard), "TRAIN_ARGS": a.train_args,
           **{k: os.environ[k] for k in PASSED_ON if k in os.environ}}
    shard = ray.remote(num_cpus=a.cpus_per_shard, max_retries=3)(run_script)
    ray.get([shard.remote("shard.sh", env, (i, a.shards)) for i in range(1, a.shards + 1)])
    finish = ray.remote(num_cpus=max(1, a.cpus_per_shard), num_gpus=a.gpus_for_train,
                        max_retries=1)(run_script)
    ray.get(finish.remote("finish.sh", env))
    return 0


if __name__ == "__main__":
    sys.exit(main())
