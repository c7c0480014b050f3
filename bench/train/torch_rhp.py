"""PyTorch implementation of the same RHP architecture and sizes as rhp-train's Burn model
(model/src/rhp/), for the training-throughput and batch-1 latency comparison of
bench/train/bench.sh. Generated inputs of the same shapes; prints one JSON line per measurement.

usage: python torch_rhp.py --neighbours 8 --steps 20 --threads 2
"""
import argparse
import json
import math
import time

import torch
import torch.nn as nn
import torch.nn.functional as Fn

H, T_F, E = 16, 25, 5
HORIZON_IDX = [4, 9, 14, 19, 24]
DT = 0.2


class AttnGlu(nn.Module):
    def __init__(self, d, heads):
        super().__init__()
        self.attn = nn.MultiheadAttention(d, heads, dropout=0.0, batch_first=True)
        self.gate = nn.Linear(d, 2 * d)
        self.norm = nn.LayerNorm(d)

    def forward(self, x, pad):
        a, _ = self.attn(x, x, x, key_padding_mask=pad, need_weights=False)
        return self.norm(x + Fn.glu(self.gate(a), dim=-1))


def sinusoids(n, d):
    pos = torch.arange(n).float()[:, None]
    i = torch.arange(0, d, 2).float()
    angle = pos / (10000 ** (i / d))
    pe = torch.zeros(n, d)
    pe[:, 0::2] = torch.sin(angle)
    pe[:, 1::2] = torch.cos(angle)
    return pe


class Encoder(nn.Module):
    def __init__(self, f, d, heads, layers):
        super().__init__()
        self.embed = nn.Linear(f, d)
        self.lstm = nn.LSTM(d, d, batch_first=True)
        self.spatial = nn.ModuleList([AttnGlu(d, heads) for _ in range(layers)])
        self.temporal = nn.ModuleList([AttnGlu(d, heads) for _ in range(layers)])
        self.register_buffer("pe", sinusoids(H, d))

    def forward(self, hist, valid):
        b, a, t, f = hist.shape
        hist = hist.masked_fill(~valid[..., None], 0.0)
        x = torch.relu(self.embed(hist.reshape(b * a, t, f)))
        x, _ = self.lstm(x)
        d = x.shape[-1]
        mask = valid[..., None].float()
        x = x.reshape(b, a, t, d) * mask
        pad = ~valid
        pad_s = pad.transpose(1, 2).reshape(b * t, a)
        pad_t = pad.reshape(b * a, t)
        for sp, tp in zip(self.spatial, self.temporal):
            s = x.transpose(1, 2).reshape(b * t, a, d)
            s = sp(s, pad_s)
            s = s.reshape(b, t, a, d).transpose(1, 2).reshape(b * a, t, d)
            s = tp(s + self.pe, pad_t)
            x = s.reshape(b, a, t, d) * mask
        return x


def pair_risk(p, ego, other):
    gx, gy, bx, by, bp, bt, ds, ts = p
    dx = ego[..., 0] - other[..., 0]
    dy = ego[..., 1] - other[..., 1]
    wx = ego[..., 2] - other[..., 2]
    wy = ego[..., 3] - other[..., 3]
    sp2 = ego[..., 2] ** 2 + ego[..., 3] ** 2
    still = sp2 < 1e-6
    sp = torch.sqrt(torch.where(still, torch.ones_like(sp2), sp2))
    cos = torch.where(still, torch.ones_like(sp), ego[..., 2] / sp)
    sin = torch.where(still, torch.zeros_like(sp), ego[..., 3] / sp)
    lon = dx * cos + dy * sin
    lat = dy * cos - dx * sin
    rs = torch.exp(-((lon / gx).abs().clamp_min(1e-12) ** bx + (lat / gy).abs().clamp_min(1e-12) ** by))
    w2 = wx * wx + wy * wy
    nm = w2 < 1e-6
    w2s = torch.where(nm, torch.ones_like(w2), w2)
    tm = -(dx * wx + dy * wy) / w2s
    dm = (dx * wy - dy * wx).abs() / torch.sqrt(w2s)
    ro = torch.exp(-((dm / ds).clamp_min(1e-12) ** bp + (tm.clamp_min(0) / ts).clamp_min(1e-12) ** bt))
    ro = torch.where(nm | (tm < 0), torch.zeros_like(ro), ro)
    return rs, ro


class Model(nn.Module):
    def __init__(self, f, j, d=64, heads=4, d_ff=128, enc=1, dec=1, modes=6):
        super().__init__()
        self.encoder = Encoder(f, d, heads, enc)
        self.coarse = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, E * 4))
        self.risk_raw = nn.Parameter(torch.tensor([13.6, 1.1, 1.0, 2.9, 8.0, -13.8, 1.5, 7.5]))
        self.register_buffer("offsets", torch.tensor([0.0, 0.0, 2.0, 2.0, 2.0, 2.0, 0.0, 0.0]))
        inten = torch.randn(j, E, 4)
        self.register_buffer("intentions", inten)
        self.embed = nn.Sequential(nn.Linear(6, d), nn.ReLU(), nn.Linear(d, d))
        self.horizon = nn.Parameter(torch.randn(E, d) * 0.1)
        self.rattn = nn.MultiheadAttention(d, heads, batch_first=True)
        self.pnorm = nn.LayerNorm(d)
        self.queries = nn.Parameter(torch.empty(modes, T_F, d))
        nn.init.xavier_uniform_(self.queries)
        self.risk_attn = nn.ModuleList([nn.MultiheadAttention(d, heads, batch_first=True) for _ in range(dec)])
        self.risk_norm = nn.ModuleList([nn.LayerNorm(d) for _ in range(dec)])
        self.layers = nn.ModuleList(
            [nn.TransformerDecoderLayer(d, heads, d_ff, dropout=0.0, activation="gelu", batch_first=True) for _ in range(dec)]
        )
        self.out = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, 7))
        self.mode = nn.Sequential(nn.Linear(d, d), nn.ReLU(), nn.Linear(d, 1))
        self.register_buffer("t", torch.arange(1, T_F + 1).float() * DT)

    def forward(self, hist, valid, last):
        b, a = hist.shape[:2]
        ctx = self.encoder(hist, valid)
        d = ctx.shape[-1]
        th = self.t[HORIZON_IDX]
        cv_end = torch.cat(
            [last[:, :, None, :2] + last[:, :, None, 2:] * th[None, None, :, None], last[:, :, None, 2:].expand(b, a, E, 2)], -1
        )
        coarse = cv_end + self.coarse(ctx[:, :, -1]).reshape(b, a, E, 4)
        p = Fn.softplus(self.risk_raw) + self.offsets
        nbr = coarse[:, 1:]
        j = self.intentions.shape[0]
        rs, ro = pair_risk(p, self.intentions[None, :, None], nbr[:, None])
        nv = valid[:, 1:, -1][:, None, :, None]
        rs = (rs * nv).sum(2)
        ro = (ro * nv).sum(2)
        x = torch.cat([self.intentions[None].expand(b, j, E, 4), rs[..., None], ro[..., None]], -1)
        emb = self.embed(x) + self.horizon
        keys = emb.reshape(b * j, E, d)
        out, w = self.rattn(keys[:, :1], keys, keys)
        P = self.pnorm(out.reshape(b, j, d))
        c = self.queries.shape[0]
        q = self.queries[None].expand(b, c, T_F, d)
        mem = ctx[:, 0][:, None].expand(b, c, H, d).reshape(b * c, H, d)
        for attn, norm, layer in zip(self.risk_attn, self.risk_norm, self.layers):
            flat = q.reshape(b, c * T_F, d)
            att, _ = attn(flat, P, P, need_weights=False)
            q = norm(flat + att).reshape(b * c, T_F, d)
            q = layer(q, mem).reshape(b, c, T_F, d)
        raw = self.out(q)
        logits = self.mode(q.mean(2)).squeeze(-1)
        cv = last[:, 0, None, None, :2] + last[:, 0, None, None, 2:] * self.t[None, None, :, None]
        mu = cv + raw[..., :2]
        sigma = Fn.softplus(raw[..., 2:4]) + 1e-3
        rho = torch.tanh(raw[..., 4]) * 0.99
        vel = last[:, 0, None, None, 2:] + raw[..., 5:7]
        return mu, sigma, rho, vel, Fn.log_softmax(logits, -1), coarse


def loss_fn(out, fut, ends, ends_valid):
    mu, sigma, rho, vel, logp, coarse = out
    u, v = fut[..., :2], fut[..., 2:]
    err = (mu.detach() - u[:, None]).norm(dim=-1).mean(-1)
    a = err.argmin(1)
    oh = Fn.one_hot(a, mu.shape[1]).float()
    pick = lambda x: (x * oh.reshape(*oh.shape, *([1] * (x.dim() - 2)))).sum(1)
    m, s, r, vv = pick(mu), pick(sigma), pick(rho), pick(vel)
    z = (u - m) / s
    one = 1 - r * r
    nll = (s.log().sum(-1) + 0.5 * one.log() + (z[..., 0] ** 2 + z[..., 1] ** 2 - 2 * r * z[..., 0] * z[..., 1]) / (2 * one) + math.log(2 * math.pi)).mean()
    vmse = ((vv - v) ** 2).sum(-1).mean()
    ce = -(logp * oh).sum(1).mean()
    w = ends_valid[..., None].float()
    cl = (((coarse - ends) ** 2) * w).sum() / (w.sum() * 4).clamp_min(1)
    return cl + nll + vmse + ce


def batch(b, n, f):
    a = n + 1
    hist = torch.randn(b, a, H, f)
    hist[..., 2] += 25.0
    valid = torch.ones(b, a, H, dtype=torch.bool)
    last = hist[:, :, -1, :4].clone()
    fut = torch.randn(b, T_F, 4) + torch.tensor([0.0, 0.0, 25.0, 0.0])
    ends = torch.randn(b, a, E, 4)
    ends_valid = torch.ones(b, a, E, dtype=torch.bool)
    return hist, valid, last, fut, ends, ends_valid


def profile(model, hist, valid, last, fut, ends, ends_valid, steps):
    """Each part timed alone, forward and forward + backward of the sum of its output (ms,
    medians), on the same shapes as train/examples/profile.rs."""
    def timed(fn):
        fn()
        ts = []
        for _ in range(steps):
            t = time.perf_counter()
            fn()
            ts.append((time.perf_counter() - t) * 1e3)
        return sorted(ts)[len(ts) // 2]

    b, a = hist.shape[:2]
    d, j = 64, model.intentions.shape[0]
    ctx = torch.randn(b, a, H, d, requires_grad=True)
    ends_g = (torch.randn(b, a - 1, E, 4) * 10).requires_grad_()
    risk_in = torch.rand(b, j, E, 2, requires_grad=True)
    memory = torch.randn(b, j, d, requires_grad=True)
    p = lambda: Fn.softplus(model.risk_raw) + model.offsets

    def enc(bw):
        out = model.encoder(hist, valid)
        (out.sum().backward() if bw else None)

    def risk(bw):
        rs, ro = pair_risk(p(), model.intentions[None, :, None], ends_g[:, None])
        nv = valid[:, 1:, -1][:, None, :, None]
        out = (rs * nv).sum(2).sum() + (ro * nv).sum(2).sum()
        (out.backward() if bw else None)

    def prof(bw):
        x = torch.cat([model.intentions[None].expand(b, j, E, 4), risk_in], -1)
        emb = model.embed(x) + model.horizon
        keys = emb.reshape(b * j, E, d)
        out, w = model.rattn(keys[:, :1], keys, keys)
        s = model.pnorm(out.reshape(b, j, d)).sum() + w.sum()
        (s.backward() if bw else None)

    def dec(bw):
        c = model.queries.shape[0]
        q = model.queries[None].expand(b, c, T_F, d)
        mem = ctx[:, 0][:, None].expand(b, c, H, d).reshape(b * c, H, d)
        for attn, norm, layer in zip(model.risk_attn, model.risk_norm, model.layers):
            flat = q.reshape(b, c * T_F, d)
            att, _ = attn(flat, memory, memory, need_weights=False)
            q = norm(flat + att).reshape(b * c, T_F, d)
            q = layer(q, mem).reshape(b, c, T_F, d)
        s = model.out(q).sum() + model.mode(q.mean(2)).sum()
        (s.backward() if bw else None)

    def full(bw):
        loss = loss_fn(model(hist, valid, last), fut, ends, ends_valid)
        (loss.backward() if bw else None)

    for name, fn in [("encoder", enc), ("endpoint_risk", risk), ("profiler", prof), ("decoder", dec), ("model+loss", full)]:
        with torch.no_grad():
            f = timed(lambda: fn(False))
        fb = timed(lambda: fn(True))
        print(json.dumps({"part": name, "neighbours": a - 1, "forward_ms": round(f, 1), "forward_backward_ms": round(fb, 1)}))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--neighbours", type=int, default=8)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--latency-runs", type=int, default=50)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--profile", action="store_true", help="time each part alone instead")
    args = ap.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    dev = torch.device(args.device)
    f = 21
    model = Model(f, 100).to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=5e-4, eps=1e-8)
    hist, valid, last, fut, ends, ends_valid = [t.to(dev) for t in batch(args.batch, args.neighbours, f)]

    if args.profile:
        profile(model, hist, valid, last, fut, ends, ends_valid, args.steps)
        return

    def step():
        opt.zero_grad()
        loss = loss_fn(model(hist, valid, last), fut, ends, ends_valid)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 5.0)
        opt.step()
        return loss

    for _ in range(3):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    t = time.perf_counter()
    for _ in range(args.steps):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
    secs = time.perf_counter() - t
    print(json.dumps({"impl": "pytorch", "what": "train", "neighbours": args.neighbours, "batch": args.batch, "steps": args.steps, "samples_per_s": round(args.steps * args.batch / secs, 2)}))
    model.eval()
    h1, v1, l1, _, _, _ = [t.to(dev) for t in batch(1, args.neighbours, f)]
    times = []
    with torch.no_grad():
        for k in range(args.latency_runs + 5):
            t = time.perf_counter()
            out = model(h1, v1, l1)
            out[0].cpu()
            if k >= 5:
                times.append((time.perf_counter() - t) * 1e3)
    times.sort()
    print(json.dumps({"impl": "pytorch", "what": "infer", "neighbours": args.neighbours, "batch": 1, "median_ms": round(times[len(times) // 2], 3), "p90_ms": round(times[len(times) * 9 // 10], 3)}))


if __name__ == "__main__":
    main()
