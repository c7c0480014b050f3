"""Writes the committed fixtures of the authors'-training equivalence test: three optimiser
steps of the PyTorch twin (authors_net.py + authors_train.py) that rhp-train's port of the
authors' training must reproduce step for step.

For each configuration (highD, SHRP2), under train/tests/fixtures/authors_train/<config>/:
- the intention templates as MAT v7 files (variable C2, float64, zlib-compressed), with J
  intentions: ego_goal_down.mat + ego_goal_up.mat (highD), ego_goal_5s.mat (SHRP2);
- init_gda.tar, init_f.tar, init_g.tar: torch.save(module.state_dict()) of the encoder, the
  coarse endpoint predictor and the decoder before training (PyTorch's default inits, plus the
  authors' xavier-normal init of the decoder's output MLP and riskembed1; then the output
  layer rescaled so the outputs have realistic magnitudes, SHRP2's risk_para set to small
  offsets, and every parameter rounded to a multiple of 1/128; storages tagged 'cpu');
- final_gda.tar, final_f.tar, final_g.tar: the same after 3 optimiser steps;
- steps.pt: torch.save of one flat dict of tensors, for each step s in 0, 1, 2:
  s{s}.grid_feature [B, N, 16, 13], s{s}.adj [B, N], s{s}.ego_current [B, 3] (highD) / [B, 2],
  s{s}.fut [B, 25, 2] (ft, (y, x)), s{s}.v_fut [B, 25, 2] (ft/s), s{s}.mask [B, 25] (0/1),
  s{s}.foe_future [B, N, 6, 8] (m, (x, y, vx, vy) + constant-velocity channels);
  s{s}.epoch int64 [1], s{s}.lr float64 [1] (the lr that step used);
  s{s}.loss_nll, .loss_cls, .loss_mse, .loss_goal, .loss float64 [1] (computed in float32,
  before the update); s{s}.nearest int64 [B] (k*);
  s{s}.grad_norm.gda, .f, .g float64 [1] (clip_grad_norm_'s total norms, before clipping);
  step 0 only: s0.grad.<gda|f|g>.<state-dict key> (every gradient before clipping),
  s0.predicted_trajectory [B, 6, 25, 7], s0.predicted_probability [B, 6], s0.foe_goal [B, N, 5, 4];
  noise.grad.<module>.<key> and noise.final.<module>.<key> float64 [1]: the largest difference of
  the step-0 gradient and of the final parameter from the same three steps run in float64 (PyTorch's
  own float32 round-off, per tensor).
  All float32 unless said.

Parameters without a gradient (so without s0.grad.* entries, and never changed by Adam):
- highD: encoder_blocks.0.spatial.ffn.weight, encoder_blocks.0.spatial.ffn.bias (the encoder's
  unused ffn) and risk_para (the decoder's learned risk offsets, used on SHRP2 only);
- SHRP2: encoder_blocks.{0,1,2}.spatial.ffn.weight and .bias.
The generator prints the list it finds, per configuration.

Steps 0 and 1 are in epoch 0; step 2 is in epoch 1 on highD (the lr decayed once by 0.4, the
NLL weight p + 0.005 becomes p) and in epoch 10 on SHRP2 (lr 5e-4 * 0.6^10, p + 0.01 becomes p),
reached by stepping the schedulers as the authors' loop does at the end of each epoch.
Dropout is off (the risk attention's 0.3 set to 0); the modules are otherwise in train() mode.

The batches: B windows with a varied number of filled agent rows at random slots (as the
loaders leave empty neighbour slots as zero rows), ego futures continuing the history's motion
(some with a lane change), neighbours with plausible futures. In SHRP2's step 1 one window has
mask 0 on its last 5 steps, with fut and v_fut zero there as the loader's collate pads them
(its foe_future ego row keeps the true 5 s endpoint: the authors' SHRP2 loader would index
past a short future, so their data never has such a window).

usage: python bench/authors/make_train_fixtures.py [OUT]   (needs torch, numpy, scipy; CPU)
"""

import os
import sys

import numpy as np
import scipy.io
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import authors_net as an  # noqa: E402
import authors_train as at  # noqa: E402

OUT = sys.argv[1] if len(sys.argv) > 1 else "train/tests/fixtures/authors_train"
J = 100  # intentions per template set, as in the released files
B = 8
STEPS = 3
EPOCHS = {"highd": [0, 0, 1], "shrp2": [0, 0, 10]}  # the epoch of each step
# Filled agent rows (ego included) of the B windows; each step shuffles them.
FILLED = {"highd": [3, 4, 30, 8, 12, 6, 17, 22], "shrp2": [3, 4, 18, 7, 10, 5, 13, 9]}
# Target (mean, std) of the decoder's raw outputs at step 0: mu_y, mu_x (ft), sigma raw x2,
# rho raw, v_y, v_x (ft/s). Adam's first step moves every weight by about lr in the direction
# of its gradient's sign, which shifts the raw outputs coherently (sigma up, rho up, most on
# SHRP2's deeper decoder); these are chosen so that in all three steps the sigma raw values lie
# mostly inside the loss's clip (ln 5, after the net's exp) and rho mostly inside +-0.5, with a
# few entries at the clips.
RAW_TARGET = {
    "highd": [(0, 8), (0, 150), (0.9, 0.35), (0.9, 0.35), (0, 0.25), (0, 3), (0, 60)],
    "shrp2": [(0, 8), (150, 60), (0.6, 0.1), (0.6, 0.1), (-0.15, 0.15), (0, 3), (80, 30)],
}
FT = an.FT
TAU = np.arange(1, 26) * 0.2  # future steps (s)
T_HIST = (np.arange(16) - 15) * 0.2  # history steps (s), 0 = now
LANE = 12.0  # lane width (ft)


def quantise(module):
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.round(p * 128) / 128)


def smooth(u):
    """Lane-change profile 0 -> 1 over u in [0, 1], and its derivative."""
    u = np.clip(u, 0, 1)
    return 3 * u**2 - 2 * u**3, 6 * u - 6 * u**2


def templates_c2(rng, channels, sign):
    """C2 [J, 25, channels] in ft, ft/s, the files' (y, x, vy, vx[, psi]) order; some lane changes."""
    vx = sign * rng.uniform(40, 120, (J, 1))
    ax = rng.normal(0, 2, (J, 1))
    vy = rng.uniform(-1.5, 1.5, (J, 1))
    shift = rng.choice([-LANE, 0, 0, LANE], (J, 1))
    s, ds = smooth(TAU / 5)
    c2 = np.zeros((J, 25, channels))
    c2[:, :, 0] = vy * TAU + shift * s + rng.normal(0, 0.3, (J, 25))
    c2[:, :, 1] = vx * TAU + 0.5 * ax * TAU**2 + rng.normal(0, 0.5, (J, 25))
    c2[:, :, 2] = vy + shift * ds / 5 + rng.normal(0, 0.1, (J, 25))
    c2[:, :, 3] = vx + ax * TAU + rng.normal(0, 0.3, (J, 25))
    if channels > 4:
        c2[:, :, 4] = np.arctan2(c2[:, :, 2], c2[:, :, 3])
    return c2


def agent_history(rng, dataset, g, vx, vy, lane):
    """Fills one grid row [16, 13] (features 0..8); vx, vy: the current velocity (ft/s)."""
    ax = rng.normal(0, 1.5)  # over the history; vx, vy are the current velocity
    g[:, 0] = vy * T_HIST + rng.normal(0, 0.2, 16)
    g[:, 0] -= g[-1, 0]  # relative to its own current position
    g[:, 1] = vx * T_HIST + 0.5 * ax * T_HIST**2
    g[:, 2] = vy + rng.normal(0, 0.3, 16)
    g[:, 3] = vx + ax * T_HIST + rng.normal(0, 0.3, 16)
    g[:, 4] = lane if dataset == "highd" else rng.normal(0, 0.03)
    truck = rng.random() < 0.15
    g[:, 5] = rng.uniform(40, 60) if truck else rng.uniform(13, 18)  # length (ft)
    g[:, 6] = rng.uniform(7.5, 8.5) if truck else rng.uniform(5.5, 7)  # width (ft)
    g[:, 7] = rng.normal(0, 0.5, 16)
    g[:, 8] = ax + rng.normal(0, 0.5, 16)


def window(rng, dataset, n_agents, filled, direction):
    """One sample: grid [N, 16, 13], adj [N], fut, v_fut [25, 2], foe_future [N, 6, 8], ego_current."""
    grid = np.zeros((n_agents, 16, 13))
    adj = np.zeros(n_agents)
    foe = np.zeros((n_agents, 6, 8))
    sign = 1.0 if (dataset == "shrp2" or direction == 1) else -1.0
    # The ego: history at constant velocity, future continuing it (acceleration, lane change).
    vx, vy = sign * rng.uniform(60, 110), rng.uniform(-1.5, 1.5)
    lane0 = int(rng.integers(2, 5)) + (3 if direction == 1 else 0)
    agent_history(rng, dataset, grid[0], vx, vy, lane0)
    adj[0] = 1
    ax = rng.normal(0, 2)
    shift = rng.choice([-LANE, 0, 0, LANE])
    s, ds = smooth(TAU / 5)
    fut = np.stack([vy * TAU + shift * s, vx * TAU + 0.5 * ax * TAU**2], -1)
    v_fut = np.stack([vy + shift * ds / 5, vx + ax * TAU], -1)
    foe[0, 0, 0:4] = [0, 0, FT * vx, FT * vy]
    idx = [4, 9, 14, 19, 24]
    foe[0, 1:, 0:4] = FT * np.stack([fut[idx, 1], fut[idx, 0], v_fut[idx, 1], v_fut[idx, 0]], -1)
    # Neighbours at random slots.
    slots = np.sort(rng.choice(np.arange(1, n_agents), filled - 1, replace=False))
    for a in slots:
        dl = int(rng.choice([-2, -1, -1, 0, 0, 1, 1, 2]))
        y_off = dl * LANE + rng.normal(0, 1.5)
        x_off = rng.uniform(-160, 160)
        if dl == 0 and abs(x_off) < 30:
            x_off = 30 * np.sign(x_off + 1e-9) + x_off
        vxn, vyn = vx + rng.normal(0, 8), rng.normal(0, 1.0)
        g = grid[a]
        agent_history(rng, dataset, g, vxn, vyn, lane0 + dl)
        g[:, 9] = y_off
        g[:, 10] = x_off
        g[:, 11] = rng.uniform(0, 3) * np.exp(-abs(x_off) / 60)
        g[:, 12] = 0 if rng.random() < 0.3 else rng.uniform(0, 2) * np.exp(-abs(x_off) / 40)
        adj[a] = 1
        x0, y0, vx0, vy0 = FT * x_off, FT * y_off, FT * vxn, FT * vyn
        a_n = rng.normal(0, 0.5)
        lc = FT * rng.choice([-LANE, 0, 0, 0, LANE])
        k = np.arange(1, 6)
        sk, dsk = smooth(k / 5)
        foe[a, 0, 0:4] = [x0, y0, vx0, vy0]
        foe[a, 1:, 0] = x0 + vx0 * k + 0.5 * a_n * k**2
        foe[a, 1:, 1] = y0 + vy0 * k + lc * sk
        foe[a, 1:, 2] = vx0 + a_n * k
        foe[a, 1:, 3] = vy0 + lc * dsk / 5
    grid[0, :, 11] = grid[1:, :, 11].sum(0)
    grid[0, :, 12] = grid[1:, :, 12].sum(0)
    # Constant-velocity channels, from each filled row's current state.
    k = np.arange(6)[:, None]
    for a in np.flatnonzero(adj):
        x0, y0, vx0, vy0 = foe[a, 0, 0:4]
        foe[a, :, 4:8] = np.concatenate(
            [x0 + vx0 * k, y0 + vy0 * k, np.full_like(k, vx0, dtype=float), np.full_like(k, vy0, dtype=float)], 1
        )
    ego = [rng.uniform(0, 400), rng.uniform(0, 30)] + ([direction] if dataset == "highd" else [])
    return grid, adj, fut, v_fut, foe, np.array(ego)


def batch(rng, dataset, step):
    n_agents = an.CONFIGS[dataset]["agents"]
    filled = rng.permutation(FILLED[dataset])
    directions = rng.permutation([0, 1] * (B // 2))
    parts = [window(rng, dataset, n_agents, f, d) for f, d in zip(filled, directions)]
    grid, adj, fut, v_fut, foe, ego = (torch.tensor(np.stack(x), dtype=torch.float32) for x in zip(*parts))
    mask = torch.ones(B, 25)
    if dataset == "shrp2" and step == 1:
        mask[2, 20:] = 0
        fut[2, 20:] = 0
        v_fut[2, 20:] = 0
    return {
        "grid_feature": grid,
        "adj": adj,
        "ego_current": ego,
        "fut": fut,
        "v_fut": v_fut,
        "mask": mask,
        "foe_future": foe,
    }


class RawOutputs:
    """Captures the decoder's raw output-layer values (before the sigma / rho clips)."""

    def __init__(self, decoder):
        self.layer = decoder.output_model.observation_model[4]
        self.inputs = self.raw = None
        self.layer.register_forward_hook(self.hook)

    def hook(self, module, inputs, output):
        self.inputs, self.raw = inputs[0].detach(), output.detach()


def adjust_output_layer(dataset, trainer, raw, batch0):
    """Rescales the decoder's last layer so its outputs have the magnitudes of RAW_TARGET."""
    with torch.no_grad():
        trainer.forward(batch0)
        layer = raw.layer
        h = raw.inputs.reshape(-1, an.D)
        base = h @ layer.weight.T  # [25 * B * 6, 7]
        for c, (mean, std) in enumerate(RAW_TARGET[dataset]):
            scale = std / base[:, c].std()
            layer.weight[c] *= scale
            layer.bias[c] = mean - scale * base[:, c].mean()


def diagnostics(raw, traj):
    r = raw.raw
    sig, rho = r[..., 2:4], r[..., 4]
    return (
        f"sigma raw at the net's clips {int(((sig <= -1.609) | (sig >= 5.0)).sum())}, "
        f"above the loss's clip (ln 5) {int((sig > np.log(5.0)).sum())} of {sig.numel()}; "
        f"rho raw at +-0.5 {int((rho.abs() >= 0.5).sum())} of {rho.numel()}; "
        f"max |mu| {traj[..., 0:2].abs().max().item():.1f} ft, "
        f"max |v| {traj[..., 5:7].abs().max().item():.1f} ft/s"
    )


def write(dataset, seed):
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    cfg = an.CONFIGS[dataset]
    out = os.path.join(OUT, dataset)
    os.makedirs(out, exist_ok=True)
    if dataset == "highd":
        down, up = templates_c2(rng, 4, -1.0), templates_c2(rng, 4, 1.0)
        scipy.io.savemat(os.path.join(out, "ego_goal_down.mat"), {"C2": down}, do_compression=True)
        scipy.io.savemat(os.path.join(out, "ego_goal_up.mat"), {"C2": up}, do_compression=True)
        templates = an.highd_templates(down, up)
    else:
        c2 = templates_c2(rng, 5, 1.0)
        scipy.io.savemat(os.path.join(out, "ego_goal_5s.mat"), {"C2": c2}, do_compression=True)
        templates = an.shrp2_templates(c2)
    encoder = an.Encoder(cfg)
    predictor = an.EndpointPredictor(dataset)
    decoder = an.Decoder(dataset, templates)
    at.init_like_authors(decoder)
    at.disable_dropout(decoder)
    if dataset == "shrp2":
        with torch.no_grad():
            decoder.risk_para.copy_(torch.empty(11).uniform_(-0.4, 0.4))
    modules = {"gda": encoder, "f": predictor, "g": decoder}
    for m in modules.values():
        quantise(m)
    trainer = at.Trainer(dataset, encoder, predictor, decoder)
    raw = RawOutputs(decoder)
    batches = [batch(rng, dataset, s) for s in range(STEPS)]
    adjust_output_layer(dataset, trainer, raw, batches[0])
    quantise(decoder)
    for k, m in modules.items():
        torch.save(m.state_dict(), os.path.join(out, f"init_{k}.tar"))
    # The same training in float64 from the same initial values: how far PyTorch's own float32
    # run is from exact arithmetic, per tensor (the noise floor the Rust test allows beside
    # its tolerances; Adam amplifies round-off where a gradient is at the level of its epsilon).
    reference = float64_reference(dataset, modules, batches)

    steps = {}
    for s, b in enumerate(batches):
        while trainer.epoch < EPOCHS[dataset][s]:
            trainer.end_epoch()
        rec = trainer.step(b)
        p = f"s{s}."
        for name, value in b.items():
            steps[p + name] = value
        steps[p + "epoch"] = torch.tensor([rec["epoch"]], dtype=torch.int64)
        steps[p + "lr"] = torch.tensor([rec["lr"]], dtype=torch.float64)
        for name, value in rec["terms"].items():
            steps[p + ("loss" if name == "loss" else "loss_" + name)] = value.double().reshape(1)
        steps[p + "nearest"] = rec["nearest"].to(torch.int64)
        for k, norm in rec["grad_norms"].items():
            steps[f"{p}grad_norm.{k}"] = norm.double().reshape(1)
        if s == 0:
            for k, grads in rec["grads"].items():
                for name, g in grads.items():
                    steps[f"{p}grad.{k}.{name}"] = g
            for name in ("predicted_trajectory", "predicted_probability", "foe_goal"):
                steps[p + name] = rec[name]
            print(f"{dataset}: parameters without gradient: {rec['no_grad']}")
        t = rec["terms"]
        n = rec["grad_norms"]
        print(
            f"{dataset} step {s} (epoch {rec['epoch']}, lr {rec['lr']:.6g}): "
            f"loss {t['loss'].item():.6g} = nll {t['nll'].item():.6g}, cls {t['cls'].item():.6g}, "
            f"mse {t['mse'].item():.6g}, goal {t['goal'].item():.6g}; "
            f"grad norms gda {n['gda'].item():.6g}, f {n['f'].item():.6g}, g {n['g'].item():.6g} "
            f"(clipped: {[k for k in ('gda', 'f', 'g') if n[k].item() > at.CLIP_NORM]}); "
            f"nearest {rec['nearest'].tolist()}"
        )
        print("    " + diagnostics(raw, rec["predicted_trajectory"]))
    for k, grads in reference["grads"].items():
        for name, g64 in grads.items():
            g32 = steps[f"s0.grad.{k}.{name}"].double()
            steps[f"noise.grad.{k}.{name}"] = (g32 - g64).abs().max().reshape(1)
    for k, m in modules.items():
        for name, p32 in m.state_dict().items():
            p64 = reference["final"][k][name]
            steps[f"noise.final.{k}.{name}"] = (p32.double() - p64).abs().max().reshape(1)
    worst = max(
        (v.item() / max(steps[key.replace("noise.grad.", "s0.grad.")].abs().max().item(), 1e-30), key)
        for key, v in steps.items()
        if key.startswith("noise.grad.")
    )
    print(f"{dataset}: float32 against float64, worst gradient (relative to its tensor): {worst[0]:.2e} ({worst[1]})")
    torch.save(steps, os.path.join(out, "steps.pt"))
    for k, m in modules.items():
        torch.save(m.state_dict(), os.path.join(out, f"final_{k}.tar"))


def float64_reference(dataset, modules, batches):
    """The three steps again in float64: the first step's gradients and the final parameters."""
    import copy

    twins = {k: copy.deepcopy(m).double() for k, m in modules.items()}
    # The templates are a plain tensor attribute, not a buffer: .double() leaves them.
    twins["g"].templates = twins["g"].templates.double()
    trainer = at.Trainer(dataset, twins["gda"], twins["f"], twins["g"])
    grads = None
    for s, b in enumerate(batches):
        while trainer.epoch < EPOCHS[dataset][s]:
            trainer.end_epoch()
        rec = trainer.step({k: v.double() for k, v in b.items()})
        if s == 0:
            grads = rec["grads"]
    final = {k: {n: v.double() for n, v in m.state_dict().items()} for k, m in twins.items()}
    return {"grads": grads, "final": final}


if __name__ == "__main__":
    write("highd", 27)
    write("shrp2", 28)
