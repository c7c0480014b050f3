"""The authors' RHP network, written in this project from ../shared/design/AUTHORS-CODE.md.

A twin of the released models for the equivalence test of rhp-train's port
(train/src/authors/): the same parameter names, shapes and forward pass as the three modules
the authors save (`epoch*_gda.tar` encoder, `epoch*_f.tar` coarse endpoint predictor,
`epoch*_g.tar` risk profiler + decoder), inference only (no dropout, no losses).

Conventions kept on purpose, because the released weights expect them:
- grid features in feet, positions in the loader's (y, x) order; coarse endpoints in metres,
  (x, y, vx, vy); outputs in feet, (y, x) order;
- no padding mask in the encoder; 4 heads of 48 with scores scaled by 1/8; one LayerNorm used
  twice per encoder block; the temporal residual adds the block input;
- one risk cross-attention shared by every decoder layer; PyTorch's post-norm decoder layer
  with a causal mask; sigma = exp(clip(raw, -1.609, 5)), rho = clip(raw, -0.5, 0.5);
- fixed future-risk constants on highD, learned offsets (clamped at 1) on SHRP2.
"""

import math

import numpy as np
import torch
from torch import nn

FT = 0.3048  # metres per foot

# The two configurations: encoder blocks, decoder layers, agents, risk-embedding inputs.
CONFIGS = {
    "highd": {"blocks": 1, "layers": 1, "agents": 31, "embed_in": 12},
    "shrp2": {"blocks": 3, "layers": 2, "agents": 19, "embed_in": 13},
}

D = 64  # hidden width
HEADS, HEAD_W = 4, 48  # the custom attentions: 4 heads of 48 (inner width 192)
T_HIST, T_FUT, MODES, HORIZONS = 16, 25, 6, 5


def split_heads_attend(q, k, v):
    """Head-major multi-head attention over the second-to-last axis, scores / sqrt(64)."""
    qs = torch.stack(q.split(HEAD_W, -1))  # [H, ..., Lq, 48]
    ks = torch.stack(k.split(HEAD_W, -1))
    vs = torch.stack(v.split(HEAD_W, -1))
    a = torch.softmax(qs @ ks.transpose(-1, -2) / math.sqrt(D), -1)
    out = a @ vs  # [H, ..., Lq, 48]
    return torch.cat(list(out), -1), a


class Glu(nn.Module):
    def __init__(self, n_in, n_out):
        super().__init__()
        self.activation_layer = nn.Linear(n_in, n_out)
        self.gated_layer = nn.Linear(n_in, n_out)

    def forward(self, x):
        return self.activation_layer(x) * torch.sigmoid(self.gated_layer(x))


class Projections(nn.Module):
    """qff, kff, vff (64 -> 192) and ffn (192 -> 64); the encoder never applies its ffn."""

    def __init__(self):
        super().__init__()
        self.qff = nn.Linear(D, HEADS * HEAD_W)
        self.kff = nn.Linear(D, HEADS * HEAD_W)
        self.vff = nn.Linear(D, HEADS * HEAD_W)
        self.ffn = nn.Linear(HEADS * HEAD_W, D)


class PositionEncoding(nn.Module):
    def __init__(self):
        super().__init__()
        pe = torch.zeros(T_HIST, D)
        for pos in range(T_HIST):
            for i in range(0, D, 2):
                pe[pos, i] = math.sin(pos / 10000 ** (2 * i / D))
                pe[pos, i + 1] = math.cos(pos / 10000 ** (2 * (i + 1) / D))
        self.register_buffer("pe", pe[None, None])


class Norm(nn.Module):
    def __init__(self):
        super().__init__()
        self.normalize = nn.LayerNorm(D)


class EncoderBlock(nn.Module):
    def __init__(self):
        super().__init__()
        self.spatial = Projections()
        self.first_glu = Glu(HEADS * HEAD_W, D)
        self.second_glu = Glu(HEADS * HEAD_W, D)
        self.position_encoding = PositionEncoding()
        self.qt = nn.Linear(D, HEADS * HEAD_W)
        self.kt = nn.Linear(D, HEADS * HEAD_W)
        self.vt = nn.Linear(D, HEADS * HEAD_W)
        self.addAndNorm = Norm()

    def forward(self, x):  # [B, N, T, 64]
        g = x.transpose(1, 2)  # [B, T, N, 64]: attention over agents at each step
        sp = self.spatial
        s, _ = split_heads_attend(sp.qff(g), sp.kff(g), sp.vff(g))
        u = self.addAndNorm.normalize(g + self.first_glu(s))
        u = u.transpose(1, 2) + self.position_encoding.pe[:, :, : x.shape[2]]
        t, _ = split_heads_attend(self.qt(u), self.kt(u), self.vt(u))
        return self.addAndNorm.normalize(x + self.second_glu(t))


class Encoder(nn.Module):
    """`_gda.tar`: Linear(13, 32) + ELU, LSTM(32, 64), encoder blocks."""

    def __init__(self, cfg):
        super().__init__()
        self.linear1 = nn.Linear(13, 32)
        self.lstm = nn.LSTM(32, D, batch_first=True)
        self.encoder_blocks = nn.ModuleList(EncoderBlock() for _ in range(cfg["blocks"]))

    def forward(self, grid):  # [B, N, 16, 13], adj is not used
        b, n, t, f = grid.shape
        h, _ = self.lstm(nn.functional.elu(self.linear1(grid.reshape(b * n, t, f))))
        h = h.reshape(b, n, t, D)
        for block in self.encoder_blocks:
            h = block(h)
        return h


class EndpointPredictor(nn.Module):
    """`_f.tar`: one Linear on the flattened history, hand-set scales, masked by adj."""

    def __init__(self, dataset):
        super().__init__()
        self.dataset = dataset
        self.goal_pred = nn.Linear(T_HIST * D, HORIZONS * 4)

    def forward(self, grid, adj, values):
        b, n = grid.shape[:2]
        o = self.goal_pred(values.reshape(b, n, -1)).reshape(b, n, HORIZONS, 4)
        ref = grid[:, :, -1, 9:11]  # (y_rel, x_rel) ft, constant over the horizons
        sx, sy = (10.0, 1.0) if self.dataset == "highd" else (20.0, 5.0)
        x = o[..., 0] * sx + FT * ref[:, :, None, 1]
        y = o[..., 1] * sy + FT * ref[:, :, None, 0]
        out = torch.stack([x, y, o[..., 2], o[..., 3]], -1) * adj[:, :, None, None]
        vx_scale, vy_scale = (10.0, 1.0) if self.dataset == "highd" else (20.0, 5.0)
        return out * torch.tensor([1.0, 1.0, vx_scale, vy_scale])


class Decoder(nn.Module):
    """`_g.tar`: future risk of each intention, horizon attention, transformer decoder."""

    def __init__(self, dataset, templates):
        super().__init__()
        cfg = CONFIGS[dataset]
        self.dataset = dataset
        # Templates in feet, (x, y, vx, vy[, psi]); highD: [2, J, 5, 4], SHRP2: [J, 5, 5].
        self.templates = templates
        self.Q = nn.Parameter(torch.empty(T_FUT, 1, MODES, D))
        self.risk_para = nn.Parameter(torch.zeros(11))
        self.risk_attn_layers = nn.MultiheadAttention(D, HEADS, dropout=0.3)
        self.tx_decoder = nn.ModuleList(
            nn.TransformerDecoderLayer(D, HEADS, dim_feedforward=384, dropout=0.0)
            for _ in range(cfg["layers"])
        )
        self.output_model = nn.Module()
        self.output_model.observation_model = nn.Sequential(
            nn.Linear(D, D), nn.ReLU(), nn.Linear(D, D), nn.ReLU(), nn.Linear(D, 7)
        )
        self.mlp_prob = nn.Linear(T_FUT, 1)
        self.prob_predictor = nn.Linear(D, 1)
        self.riskembed1 = nn.Sequential(nn.Linear(cfg["embed_in"], D))
        self.transition_encode = Projections()
        nn.init.xavier_uniform_(self.Q)

    def risk(self, ego_current, foe, grid):
        """Directional subjective and objective risk of every template: 2 x [B, J, 5, 4]."""
        b = grid.shape[0]
        if self.dataset == "highd":
            e = self.templates[ego_current[:, 2].long()]  # [B, J, 5, 4] by direction
        else:
            e = self.templates[None].expand(b, -1, -1, -1)
        nb = foe[:, 1:, 1:, :]  # neighbours' coarse endpoints [B, M, 5, 4] (m)
        ep = FT * e[:, :, None, :, 0:2]  # [B, J, 1, 5, 2]
        ev = FT * e[:, :, None, :, 2:4]
        fp = nb[:, None, :, :, 0:2]  # [B, 1, M, 5, 2]
        fv = nb[:, None, :, :, 2:4]
        ed = FT * grid[:, 0, 0, 5:7][:, None, None, None, :]  # length, width at step 0
        fd = FT * grid[:, 1:, 0, 5:7][:, None, :, None, :]
        if self.dataset == "shrp2":
            fd = torch.stack([torch.full_like(fd[..., 0], 2.0), fd[..., 1]], -1)
        eps = 1e-2
        dx, dy = ep[..., 0] - fp[..., 0], ep[..., 1] - fp[..., 1]
        gap_x = torch.clamp(dx.abs() - 0.5 * (ed[..., 0] + fd[..., 0]), min=0) * dx / (dx.abs() + eps)
        gap_y = torch.clamp(dy.abs() - 0.5 * (ed[..., 1] + fd[..., 1]), min=0) * dy / (dy.abs() + eps)
        norm = torch.sqrt(gap_x**2 + gap_y**2 + 1e-8)
        cos_t, sin_t = (gap_x / norm).abs(), 5 * (gap_y / norm).abs()
        right, up = (gap_x > 0).float(), (gap_y > 0).float()
        dvx = -(ev[..., 0] - fv[..., 0]) * gap_x / (gap_x.abs() + eps)
        if self.dataset == "highd":
            dvy = -(ev[..., 1] - fv[..., 1]) * gap_y / (gap_y.abs() + eps)
        else:
            dvy = fv[..., 1] * gap_y / (gap_y.abs() + eps)
        speed_x, speed_y = ev[..., 0].abs(), ev[..., 1].abs()
        if self.dataset == "highd":
            gx, gy, bx, by = speed_x, 0.03 * speed_x, 0.04 * speed_x + 2, 5.5
            d_, t_, bp, bt = 1.0, 2.0, 5.0, 3.0
        else:
            p = self.risk_para
            gx = torch.clamp(speed_x * (1.5 + p[0]) + p[1] + 2, min=1)
            gy = torch.clamp(speed_y * (1.5 + p[2]) + p[3] + 1, min=1)
            bx = torch.clamp(speed_x * (0.04 + p[4]) + p[5] + 2, min=1)
            by = torch.clamp(p[6] + 5.5, min=1)
            d_ = torch.clamp(p[7] + 5, min=1)
            t_ = torch.clamp(p[8] + 7.5, min=1)
            bp = torch.clamp(p[9] + 5, min=1)
            bt = torch.clamp(p[10] + 3, min=1)
        present = (fp[..., 0] != 0).float()
        s = torch.exp(-(gap_x / gx).abs() ** bx - (gap_y / gy).abs() ** by) * present
        v2 = dvx**2 + dvy**2
        moving = ((torch.sqrt(v2) != 0) & (gap_x**2 + gap_y**2 > 0)).float()
        dm2 = (dvx * gap_y - dvy * gap_x) ** 2 / (v2 + 1e-4)
        td = -(dvx * gap_x + dvy * gap_y) / (v2 + 1e-4)
        td = 1 / torch.clamp(1 / (td + 1e-4), min=1e-4)
        o = torch.exp(-((dm2 / d_) ** bp)) * torch.exp(-((td / t_) ** bt)) * moving * present

        def directional(r):  # sums over the M neighbours: x right, x left, y up, y down
            rx, ry = r * cos_t, r * sin_t
            return torch.stack(
                [(rx * right).sum(2), (rx * (1 - right)).sum(2), (ry * up).sum(2), (ry * (1 - up)).sum(2)], -1
            )

        scale = [350.0, 16.0, 100.0, 2.0] if self.dataset == "highd" else [350.0, 80.0, 70.0, 10.0, 1.0]
        return directional(s), directional(o), e / torch.tensor(scale)

    def forward(self, values, ego_current, foe, grid):
        b = values.shape[0]
        s_risk, o_risk, e_norm = self.risk(ego_current, foe, grid)
        r = self.riskembed1(torch.cat([s_risk, o_risk, e_norm], -1))  # [B, J, 5, 64]
        te = self.transition_encode
        p, _ = split_heads_attend(te.qff(r[:, :, 0:1]), te.kff(r), te.vff(r))
        p = te.ffn(p[:, :, 0])  # [B, J, 64]
        # Sequence-first tensors with batch index b * 6 + k.
        memory = p.transpose(0, 1).repeat_interleave(MODES, 1)  # [J, B*6, 64]
        context = values.transpose(0, 1).repeat_interleave(MODES, 1)  # [16, B*6, 64]
        out = self.Q.expand(-1, b, -1, -1).reshape(T_FUT, b * MODES, D)
        causal = torch.triu(torch.ones(T_FUT, T_FUT), diagonal=1).bool()
        for layer in self.tx_decoder:
            out = out + self.risk_attn_layers(out, memory, memory, need_weights=False)[0]
            out = layer(out, context, tgt_mask=causal)
        raw = self.output_model.observation_model(out)  # [25, B*6, 7]
        mu = raw[..., 0:2]
        sigma = torch.exp(torch.clamp(raw[..., 2:4], -1.609, 5.0))
        rho = torch.clamp(raw[..., 4:5], -0.5, 0.5)
        traj = torch.cat([mu, sigma, rho, raw[..., 5:7]], -1)
        traj = traj.reshape(T_FUT, b, MODES, 7).permute(1, 2, 0, 3)  # [B, 6, 25, 7]
        h = out.reshape(T_FUT, b, MODES, D).permute(2, 1, 3, 0)  # [6, B, 64, 25]
        logits = self.prob_predictor(self.mlp_prob(h)[..., 0])[..., 0]  # [6, B]
        return traj, torch.softmax(logits, 0).transpose(0, 1), (s_risk, o_risk)


def highd_templates(c2_down, c2_up):
    """[2, J, 5, 4] from the two `C2` arrays [J, >=25, 4] (ft): 1..5 s, (x, y, vx, vy), +1e-4."""
    steps = [4, 9, 14, 19, 24]
    t = torch.tensor(np.stack([c2_down[:, steps], c2_up[:, steps]]), dtype=torch.float32)
    return t[..., [1, 0, 3, 2]] + 1e-4


def shrp2_templates(c2):
    """[J, 5, 5] from `C2` [J, >=25, 5] (ft): 1..5 s, (x, y, vx, vy, psi)."""
    t = torch.tensor(c2[:, [4, 9, 14, 19, 24]], dtype=torch.float32)
    return t[..., [1, 0, 3, 2, 4]]


def run(dataset, encoder, predictor, decoder, grid, adj, ego_current):
    """The three modules in the order of the authors' evaluation."""
    values = encoder(grid)
    foe_goal = predictor(grid, adj, values)
    current = torch.zeros_like(foe_goal[:, :, 0:1])  # dropped by the decoder
    traj, prob, risks = decoder(values[:, 0], ego_current, torch.cat([current, foe_goal], 2), grid)
    return traj, prob, foe_goal, risks
