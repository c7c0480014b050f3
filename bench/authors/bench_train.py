"""The PyTorch side of bench/train/authors.sh: the authors' network (authors_net.py) trained
their way (authors_train.py: their loss, dropout 0.3 on the risk attention, three Adam
optimisers each clipping its own module to a global norm of 10), and batch-1 inference.

  bench_train.py write DIR [--dataset highd|shrp2] [--batch 128] [--seed 0]
      writes DIR in make_train_fixtures.py's layout with one step: the J = 100 intention
      templates, init_gda.tar / init_f.tar / init_g.tar (PyTorch's default initialisation plus
      the authors' own), and steps.pt with step 0's batch (s0.grid_feature ... s0.foe_future,
      generated windows with a random number of filled agent rows) and its loss terms computed
      with dropout off (s0.loss ...), which the Burn side must reproduce before it is timed.
  bench_train.py time DIR [--dataset highd|shrp2] [--steps 20] [--threads T] [--latency-runs 50]
                   [--device cpu|cuda]
      trains on that batch from those weights (3 untimed steps, then --steps timed ones) and
      times batch-1 inference (the first window, eval mode, no autograd); prints one JSON line
      per measurement, in the fields of bench/train/bench.sh.
"""

import argparse
import json
import os
import sys
import time

import numpy as np
import scipy.io
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import authors_net as an  # noqa: E402
import authors_train as at  # noqa: E402
import make_train_fixtures as mtf  # noqa: E402

BATCH_KEYS = ("grid_feature", "adj", "ego_current", "fut", "v_fut", "mask", "foe_future")


def modules_of(dataset, templates):
    encoder = an.Encoder(an.CONFIGS[dataset])
    predictor = an.EndpointPredictor(dataset)
    decoder = an.Decoder(dataset, templates)
    at.init_like_authors(decoder)
    return {"gda": encoder, "f": predictor, "g": decoder}


def read_templates(dataset, folder):
    c2 = lambda name: scipy.io.loadmat(os.path.join(folder, name))["C2"]  # noqa: E731
    if dataset == "highd":
        return an.highd_templates(c2("ego_goal_down.mat"), c2("ego_goal_up.mat"))
    return an.shrp2_templates(c2("ego_goal_5s.mat"))


def write(args):
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    ds, out = args.dataset, args.dir
    os.makedirs(out, exist_ok=True)
    if ds == "highd":
        down, up = mtf.templates_c2(rng, 4, -1.0), mtf.templates_c2(rng, 4, 1.0)
        scipy.io.savemat(os.path.join(out, "ego_goal_down.mat"), {"C2": down}, do_compression=True)
        scipy.io.savemat(os.path.join(out, "ego_goal_up.mat"), {"C2": up}, do_compression=True)
    else:
        c2 = mtf.templates_c2(rng, 5, 1.0)
        scipy.io.savemat(os.path.join(out, "ego_goal_5s.mat"), {"C2": c2}, do_compression=True)
    modules = modules_of(ds, read_templates(ds, out))
    for k, m in modules.items():
        torch.save(m.state_dict(), os.path.join(out, f"init_{k}.tar"))
    agents = an.CONFIGS[ds]["agents"]
    parts = [
        mtf.window(rng, ds, agents, int(rng.integers(2, agents + 1)), int(rng.integers(0, 2)))
        for _ in range(args.batch)
    ]
    stacked = [torch.tensor(np.stack(x), dtype=torch.float32) for x in zip(*parts)]
    batch = dict(zip(("grid_feature", "adj", "fut", "v_fut", "foe_future", "ego_current"), stacked))
    batch["mask"] = torch.ones(args.batch, 25)
    trainer = at.Trainer(ds, *modules.values())
    for m in modules.values():
        m.eval()  # dropout off: the loss the Burn side must reproduce
    with torch.no_grad():
        traj, prob, foe_goal = trainer.forward(batch)
        terms, _ = trainer.losses(batch, traj, prob, foe_goal)
    steps = {f"s0.{k}": batch[k] for k in BATCH_KEYS}
    steps["s0.epoch"] = torch.tensor([0], dtype=torch.int64)
    for name, value in terms.items():
        steps["s0." + ("loss" if name == "loss" else "loss_" + name)] = value.double().reshape(1)
    torch.save(steps, os.path.join(out, "steps.pt"))
    print(f"{ds}: wrote {out} (batch {args.batch}, {agents} agent rows, loss {terms['loss'].item():.6g})", file=sys.stderr)


def time_it(args):
    torch.set_num_threads(args.threads)
    ds, folder, dev = args.dataset, args.dir, torch.device(args.device)
    modules = modules_of(ds, read_templates(ds, folder))
    for k, m in modules.items():
        m.load_state_dict(torch.load(os.path.join(folder, f"init_{k}.tar")))
        m.to(dev)
    # The templates are a plain tensor attribute, which Module.to leaves where it is.
    modules["g"].templates = modules["g"].templates.to(dev)
    steps = torch.load(os.path.join(folder, "steps.pt"))
    batch = {k: steps[f"s0.{k}"].to(dev) for k in BATCH_KEYS}
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    b = batch["grid_feature"].shape[0]
    n = an.CONFIGS[ds]["agents"] - 1
    trainer = at.Trainer(ds, *modules.values())  # train() mode: dropout 0.3 on the risk attention
    loss0 = steps["s0.loss"].item()

    def train_step():
        terms = trainer.backward(batch)[0]
        trainer.update()
        return terms["loss"].item()

    for _ in range(3):
        train_step()
    sync()
    t = time.perf_counter()
    for _ in range(args.steps):
        loss_last = train_step()
    sync()
    secs = time.perf_counter() - t
    common = {"impl": "pytorch", "model": "authors", "dataset": ds, "neighbours": n}
    print(json.dumps({**common, "what": "train", "batch": b, "steps": args.steps,
                      "samples_per_s": round(args.steps * b / secs, 2), "loss0": loss0, "loss_last": loss_last}))
    for m in modules.values():
        m.eval()
    one = {k: v[:1] for k, v in batch.items()}
    times = []
    with torch.no_grad():
        for k in range(args.latency_runs + 5):
            t = time.perf_counter()
            trainer.forward(one)
            sync()
            if k >= 5:
                times.append((time.perf_counter() - t) * 1e3)
    times.sort()
    print(json.dumps({**common, "what": "infer", "batch": 1, "median_ms": round(times[len(times) // 2], 3),
                      "p90_ms": round(times[len(times) * 9 // 10], 3)}))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("command", choices=["write", "time"])
    p.add_argument("dir")
    p.add_argument("--dataset", choices=["highd", "shrp2"], default="highd")
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=20)
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--latency-runs", type=int, default=50)
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    write(args) if args.command == "write" else time_it(args)


if __name__ == "__main__":
    main()
