"""The authors' RHP training step, written in this project from ../shared/design/AUTHORS-CODE.md
(sections 3 and 4), on the network of authors_net.py.

A twin of what the authors' train_highD.py / train_shrp2.py do with one batch, for the
step-for-step training equivalence test of rhp-train's port (make_train_fixtures.py writes its
fixtures). Kept on purpose, because that is what their training optimises:
- the best mode k* is the argmin of the masked summed L2 distance of the 25 positions;
- the NLL is taken over every mode, weighted by the mode probability (not detached, plus a
  small offset early in training), and reads the sigma channel, already exp'd by the network,
  as a log-std again (clipped to [-1.609, 5]); rho is clipped to +-0.5 again; no log(2 pi);
- the classification term is a cross-entropy whose logits are the softmaxed probabilities;
- the MSE on the best mode covers positions and velocities; the coarse-endpoint loss is a
  summed square error over agents, horizons and the four components, divided by the number
  of valid agents;
- the decoder sees the coarse endpoints detached;
- three Adam optimisers with their own norm clipping at 10, and per-epoch exponential decay.
"""

import math

import torch
from torch import nn

import authors_net as an

LR = 5e-4
GAMMA = {"highd": 0.4, "shrp2": 0.6}  # ExponentialLR, stepped once per epoch
CLIP_NORM = 10.0
LOG_STD_RANGE = (-1.609, 5.0)  # the loss's clip of the sigma channel
RHO_LIMIT = 0.5
CLS_WEIGHT, CLS_OFFSET = 100.0, 1.2
GOAL_DIVISOR = {"highd": 5.0, "shrp2": 2.0}
ORDER = ["g", "f", "gda"]  # the authors' order of the modules in each phase: decoder, endpoint predictor, encoder


def nll_offset(dataset, epoch):
    """What is added to the mode probability in the NLL weight; None once it is p alone."""
    if dataset == "highd":
        return 0.005 if epoch < 1 else None
    return 0.01 if epoch < 10 else None


def nearest_mode(traj, fut, mask):
    """k* [B]: the mode whose positions are closest to fut, summed over the masked steps."""
    with torch.no_grad():
        dist = (traj[..., 0:2] - fut[:, None]).norm(dim=-1)  # [B, 6, 25]
        return (dist * mask[:, None]).sum(-1).argmin(-1)


def nll_loss(traj, prob, fut, mask, offset):
    """Probability-weighted bivariate Gaussian NLL over all modes, / the number of windows."""
    windows = mask[:, 0].sum()
    total = 0
    for k in range(traj.shape[1]):
        mode = traj[:, k]  # [B, 25, 7]
        dx = fut[..., 0] - mode[..., 0]
        dy = fut[..., 1] - mode[..., 1]
        # The sigma channel is exp(clip(raw)) already; the loss takes it as a log-std once more.
        log_s1 = torch.clamp(mode[..., 2], *LOG_STD_RANGE)
        log_s2 = torch.clamp(mode[..., 3], *LOG_STD_RANGE)
        s1, s2 = torch.exp(log_s1), torch.exp(log_s2)
        rho = torch.clamp(mode[..., 4], -RHO_LIMIT, RHO_LIMIT)
        one_m = 1 - rho**2
        log_part = log_s1 + log_s2 + 0.5 * torch.log(one_m)
        quad = (0.5 / one_m) * (dx**2 / s1**2 + dy**2 / s2**2 - 2 * rho * dx * dy / (s1 * s2))
        per_window = ((log_part + quad) * mask).sum(-1)  # [B]
        weight = prob[:, k] if offset is None else prob[:, k] + offset
        total = total + (per_window * weight).sum() / windows
    return total


def cls_loss(prob, nearest, mask):
    """Cross-entropy of k* with the softmaxed probabilities as logits, / the number of windows."""
    ce = nn.functional.cross_entropy(prob, nearest, reduction="none")
    return ce.sum() / mask[:, 0].sum()


def mse_loss(best, fut, v_fut, mask):
    """Masked mean over steps of the squared position (ft) and velocity (ft/s) errors, best mode."""
    err = (
        (best[..., 5] - v_fut[..., 0]) ** 2
        + (best[..., 6] - v_fut[..., 1]) ** 2
        + (fut[..., 0] - best[..., 0]) ** 2
        + (fut[..., 1] - best[..., 1]) ** 2
    )
    return (err * mask).sum() / mask.sum()


def goal_loss(dataset, foe_goal, foe_future, adj, mask):
    """Summed squared error of the coarse endpoints (m) / the number of valid agents."""
    err = (foe_goal - foe_future[:, :, 1:, 0:4]) ** 2
    if dataset == "highd":  # weighted by each window's first mask entry; SHRP2 has no weight
        err = err * mask[:, 0][:, None, None, None]
    return err.sum() / adj.sum()


def total_loss(dataset, nll, cls, mse, goal):
    return nll + (cls - CLS_OFFSET) * CLS_WEIGHT + mse + goal / GOAL_DIVISOR[dataset]


def init_like_authors(decoder):
    """The decoder's initialisation beyond PyTorch's defaults, as the authors construct it:
    xavier-normal weights with gain sqrt(2) and zero biases on the three output-MLP layers and
    on riskembed1 (Q xavier-uniform and risk_para zero are authors_net's already)."""
    layers = [decoder.output_model.observation_model[i] for i in (0, 2, 4)] + [decoder.riskembed1[0]]
    with torch.no_grad():
        for layer in layers:
            nn.init.xavier_normal_(layer.weight, gain=math.sqrt(2))
            nn.init.zeros_(layer.bias)


def disable_dropout(decoder):
    """The one stochastic part (attention dropout 0.3 on the shared risk attention) off."""
    decoder.risk_attn_layers.dropout = 0.0


class Trainer:
    """The three modules, their Adam optimisers and schedulers, and the epoch counter."""

    def __init__(self, dataset, encoder, predictor, decoder):
        self.dataset = dataset
        self.modules = {"gda": encoder, "f": predictor, "g": decoder}
        self.optimisers = {k: torch.optim.Adam(m.parameters(), lr=LR) for k, m in self.modules.items()}
        self.schedulers = {
            k: torch.optim.lr_scheduler.ExponentialLR(o, gamma=GAMMA[dataset]) for k, o in self.optimisers.items()
        }
        self.epoch = 0
        for m in self.modules.values():
            m.train()

    def lr(self):
        return self.optimisers["g"].param_groups[0]["lr"]

    def end_epoch(self):
        """What the authors' loop does after each epoch: one decay step of each scheduler."""
        for s in self.schedulers.values():
            s.step()
        self.epoch += 1

    def forward(self, batch):
        encoder, predictor, decoder = self.modules["gda"], self.modules["f"], self.modules["g"]
        grid, adj, foe_future = batch["grid_feature"], batch["adj"], batch["foe_future"]
        values = encoder(grid)
        foe_goal = predictor(grid, adj, values)
        foe = torch.cat([foe_future[:, :, 0:1, 0:4], foe_goal.detach()], 2)
        traj, prob, _ = decoder(values[:, 0], batch["ego_current"], foe, grid)
        return traj, prob, foe_goal

    def losses(self, batch, traj, prob, foe_goal):
        fut, v_fut, mask = batch["fut"], batch["v_fut"], batch["mask"]
        nearest = nearest_mode(traj, fut, mask)
        best = traj[torch.arange(traj.shape[0]), nearest]  # [B, 25, 7]
        terms = {
            "nll": nll_loss(traj, prob, fut, mask, nll_offset(self.dataset, self.epoch)),
            "cls": cls_loss(prob, nearest, mask),
            "mse": mse_loss(best, fut, v_fut, mask),
            "goal": goal_loss(self.dataset, foe_goal, batch["foe_future"], batch["adj"], mask),
        }
        terms["loss"] = total_loss(self.dataset, terms["nll"], terms["cls"], terms["mse"], terms["goal"])
        return terms, nearest

    def backward(self, batch):
        """Forward, loss and backward, the gradients zeroed first; returns (terms, nearest,
        traj, prob, foe_goal)."""
        traj, prob, foe_goal = self.forward(batch)
        terms, nearest = self.losses(batch, traj, prob, foe_goal)
        for k in ORDER:
            self.optimisers[k].zero_grad()
        terms["loss"].backward()
        return terms, nearest, traj, prob, foe_goal

    def update(self):
        """Clips each module's gradients to a global norm of CLIP_NORM on its own, then steps
        the three optimisers; returns the norms before clipping."""
        norms = {k: nn.utils.clip_grad_norm_(self.modules[k].parameters(), CLIP_NORM) for k in ORDER}
        for k in ORDER:
            self.optimisers[k].step()
        return norms

    def step(self, batch):
        """One optimiser step; returns what the fixtures record of it (all before the update)."""
        lr = self.lr()
        terms, nearest, traj, prob, foe_goal = self.backward(batch)
        grads = {
            k: {n: p.grad.detach().clone() for n, p in self.modules[k].named_parameters() if p.grad is not None}
            for k in ORDER
        }
        no_grad = {k: [n for n, p in self.modules[k].named_parameters() if p.grad is None] for k in ORDER}
        norms = self.update()
        return {
            "epoch": self.epoch,
            "lr": lr,
            "terms": {k: v.detach() for k, v in terms.items()},
            "nearest": nearest,
            "grad_norms": {k: v.detach() for k, v in norms.items()},
            "grads": grads,
            "no_grad": no_grad,
            "predicted_trajectory": traj.detach(),
            "predicted_probability": prob.detach(),
            "foe_goal": foe_goal.detach(),
        }
