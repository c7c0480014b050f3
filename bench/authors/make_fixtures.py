"""Writes the committed fixtures of the authors'-checkpoint import test (train/tests/authors.rs).

For each configuration (highD, SHRP2), under train/tests/fixtures/authors/<config>/:
- epoch12_gda.tar, epoch12_f.tar, epoch12_g.tar: random weights of the PyTorch twin
  (authors_net.py), saved with torch.save(module.state_dict()) as the authors do, with every
  storage tagged 'cuda:0' like files saved on a GPU;
- the intention templates as MAT v7 files (variable C2, float64, zlib-compressed, as MATLAB's
  default `save` writes them): ego_goal_down.mat + ego_goal_up.mat (highD), ego_goal_5s.mat (SHRP2);
- case.pt: a batch of 2 inputs and the twin's outputs (torch.save of a dict of tensors);
- broken/: epoch12_f.tar without `goal_pred.bias`, and one whose `goal_pred.weight` has a wrong
  shape, for the failure tests.

Weights are rounded to multiples of 1/128 so the files compress well in git (a random float32
hardly compresses); the forward pass is no easier for it.

usage: python bench/authors/make_fixtures.py [OUT]   (needs torch, numpy, scipy; CPU is enough)
"""

import os
import sys

import numpy as np
import scipy.io
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import authors_net as an  # noqa: E402

OUT = sys.argv[1] if len(sys.argv) > 1 else "train/tests/fixtures/authors"
J = 24  # intentions per template set (the released files have 100; nothing depends on it)
B = 2


def tag_cuda(storage):
    """Location tag of every saved storage: what a model trained on cuda:0 writes."""
    return "cuda:0"


def save(obj, path, cuda=True):
    if cuda:
        torch.serialization.register_package(0, tag_cuda, lambda s, loc: None)
    try:
        torch.save(obj, path)
    finally:
        if cuda:
            torch.serialization._package_registry.pop(0)


def quantise(module):
    with torch.no_grad():
        for name, p in module.named_parameters():
            p.copy_(torch.round(p * 128) / 128)


def templates_c2(rng, channels):
    """C2 [J, 25, channels] in ft, ft/s, in the files' (y, x, vy, vx[, psi]) order."""
    t = np.arange(1, 26) * 0.2
    vx = rng.uniform(40, 120, (J, 1))
    vy = rng.uniform(-3, 3, (J, 1))
    c2 = np.zeros((J, 25, channels))
    c2[:, :, 0] = vy * t + rng.normal(0, 0.5, (J, 25))
    c2[:, :, 1] = vx * t + rng.normal(0, 1.0, (J, 25))
    c2[:, :, 2] = vy + rng.normal(0, 0.2, (J, 25))
    c2[:, :, 3] = vx + rng.normal(0, 0.5, (J, 25))
    if channels > 4:
        c2[:, :, 4] = rng.normal(0, 0.05, (J, 25))
    return c2


def inputs(rng, dataset, n_agents):
    """grid [B, N, 16, 13] (ft, the loader's layout), adj [B, N], ego_current [B, 3|2]."""
    grid = np.zeros((B, n_agents, 16, 13), np.float32)
    adj = np.zeros((B, n_agents), np.float32)
    t = (np.arange(16) - 15) * 0.2
    for b, valid in enumerate([7, min(12, n_agents)]):
        adj[b, :valid] = 1
        for a in range(valid):
            sign = 1 if b == 1 else -1  # sample 1 drives toward +x (direction flag 1)
            vx = sign * rng.uniform(60, 110)
            vy = rng.uniform(-4, 4)
            g = grid[b, a]
            g[:, 0] = vy * t + rng.normal(0, 0.2, 16)
            g[:, 1] = vx * t
            g[:, 2] = vy
            g[:, 3] = vx + rng.normal(0, 0.5, 16)
            g[:, 4] = rng.integers(2, 5) if dataset == "highd" else rng.normal(0, 0.05)
            g[:, 5] = rng.uniform(13, 50)  # length ft
            g[:, 6] = rng.uniform(5.5, 8.5)  # width ft
            g[:, 7] = rng.normal(0, 0.5, 16)
            g[:, 8] = rng.normal(0, 1.5, 16)
            if a > 0:
                g[:, 9] = rng.uniform(-14, 14)  # y offset to the ego (ft)
                g[:, 10] = rng.uniform(-150, 150)
                g[:, 11] = rng.uniform(0, 3)
                g[:, 12] = rng.uniform(0, 3)
        grid[b, 0, :, 11] = grid[b, 1:, :, 11].sum(0)
        grid[b, 0, :, 12] = grid[b, 1:, :, 12].sum(0)
    ego = np.zeros((B, 3 if dataset == "highd" else 2), np.float32)
    ego[:, 0] = rng.uniform(0, 400, B)
    ego[:, 1] = rng.uniform(0, 30, B)
    if dataset == "highd":
        ego[:, 2] = [0, 1]
    return torch.from_numpy(grid), torch.from_numpy(adj), torch.from_numpy(ego)


def write(dataset, seed):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    cfg = an.CONFIGS[dataset]
    out = os.path.join(OUT, dataset)
    os.makedirs(os.path.join(out, "broken"), exist_ok=True)
    if dataset == "highd":
        down, up = templates_c2(rng, 4), templates_c2(rng, 4)
        down[:, :, 1] *= -1  # driving toward -x
        down[:, :, 3] *= -1
        scipy.io.savemat(os.path.join(out, "ego_goal_down.mat"), {"C2": down}, do_compression=True)
        scipy.io.savemat(os.path.join(out, "ego_goal_up.mat"), {"C2": up}, do_compression=True)
        templates = an.highd_templates(down, up)
    else:
        c2 = templates_c2(rng, 5)
        scipy.io.savemat(os.path.join(out, "ego_goal_5s.mat"), {"C2": c2}, do_compression=True)
        templates = an.shrp2_templates(c2)
    encoder = an.Encoder(cfg)
    predictor = an.EndpointPredictor(dataset)
    decoder = an.Decoder(dataset, templates)
    with torch.no_grad():
        # Non-trivial offsets so the clamps and the learned field are exercised.
        decoder.risk_para.copy_(torch.empty(11).uniform_(-0.4, 0.4))
        # Output biases near the clips: sigma (log-std floor -1.609) and rho (+-0.5) are
        # clipped in some steps and not in others.
        last = decoder.output_model.observation_model[4]
        last.weight.mul_(0.5)
        last.bias.copy_(torch.tensor([0.0, 0.0, -1.6, -1.5, 0.5, 0.0, 0.0]))
    for m in (encoder, predictor, decoder):
        quantise(m)
        m.eval()
    save(encoder.state_dict(), os.path.join(out, "epoch12_gda.tar"))
    save(predictor.state_dict(), os.path.join(out, "epoch12_f.tar"))
    save(decoder.state_dict(), os.path.join(out, "epoch12_g.tar"))

    grid, adj, ego = inputs(rng, dataset, cfg["agents"])
    with torch.no_grad():
        traj, prob, foe_goal, (s_risk, o_risk) = an.run(dataset, encoder, predictor, decoder, grid, adj, ego)
    case = {
        "grid_feature": grid,
        "adj": adj,
        "ego_current": ego,
        "predicted_trajectory": traj,
        "predicted_probability": prob,
        "foe_goal": foe_goal,
        "s_risk": s_risk,
        "o_risk": o_risk,
    }
    save(case, os.path.join(out, "case.pt"), cuda=False)

    f = predictor.state_dict()
    missing = {k: v for k, v in f.items() if k != "goal_pred.bias"}
    save(missing, os.path.join(out, "broken", "missing_key_f.tar"))
    wrong = dict(f)
    wrong["goal_pred.weight"] = f["goal_pred.weight"][:, :1000].clone()
    save(wrong, os.path.join(out, "broken", "wrong_shape_f.tar"))
    sig = traj[..., 2:4]
    print(
        f"{dataset}: prob {prob.numpy().round(4).tolist()}, sigma clipped "
        f"{int((sig <= np.exp(-1.609) + 1e-6).sum() + (sig >= np.exp(5.0) - 1e-3).sum())}, "
        f"rho clipped {int((traj[..., 4].abs() >= 0.5).sum())} of {traj[..., 4].numel()}, "
        f"s_risk max {s_risk.max().item():.3f}, o_risk max {o_risk.max().item():.3f}"
    )


if __name__ == "__main__":
    write("highd", 17)
    write("shrp2", 18)
