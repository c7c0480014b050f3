//! The authors' network in Burn (inference): encoder (`_gda.tar`), coarse endpoint predictor
//! (`_f.tar`), risk profiler and decoder (`_g.tar`), with their parameters in PyTorch's own
//! layouts (Linear weights `[out, in]`, packed attention projections) so a state dict maps
//! one to one. Their dense layers and their unmasked attention cores without dropout run as
//! `rhp_kernels`' fused operations on Flex (as the RHP model's do: the same maths, checked
//! against their PyTorch modules by `train/tests/authors.rs` and `authors_train.rs`); the
//! rest, and every other backend or `--kernels burn`, is Burn's composed operations.
//!
//! Units and orders are theirs: grid features in feet with positions as (y, x); coarse
//! endpoints in metres as (x, y, vx, vy); templates in feet as (x, y, vx, vy[, psi]); outputs
//! `[B, 6, 25, 7]` = (mu_y, mu_x, sigma_y, sigma_x, rho, v_y, v_x) in feet (highD's column 0
//! is lateral), probabilities `[B, 6]`.
use super::state_dict::StateDict;
use super::templates::Templates;
use super::{AuthorsDataset, FEATURES, FT, MODES};
use crate::error::{Error, Result};
use burn::module::{Module, Param, ParamId};
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::{relu, sigmoid, softmax};
use rhp_schemas::features::{FUTURE_STEPS, HISTORY_STEPS, HORIZONS};
use std::collections::HashSet;

/// Hidden width of every part.
pub const D: usize = 64;
/// Heads and head width of their own attentions (inner width 192).
const HEADS: usize = 4;
const HEAD_W: usize = 48;
/// Their score scale of the custom attentions: 1 / sqrt(64), not 1 / sqrt(48).
const CUSTOM_SCALE: f64 = 0.125;
/// Feed-forward width of the transformer decoder layers.
const D_FF: usize = 384;
/// LayerNorm epsilon (PyTorch's default).
const LN_EPS: f64 = 1e-5;

/// A tensor kept with the module (moved and saved with it) that is never trained: their
/// registered buffers and plain tensors (positional encodings, intention templates).
fn constant<const R: usize>(t: Tensor<R>) -> Param<Tensor<R>> {
    Param::from_tensor(t).set_require_grad(false)
}

/// `base ^ exponent` element-wise with PyTorch's gradients where `base` is 0: zero for the
/// exponent (a plain `exp(p ln x)` gives `0 * -inf`, NaN, there) and for the base. Their
/// learned risk-field exponents meet zero gaps (overlapping vehicles) in every batch.
fn pow_like_torch(base: Tensor<4>, exponent: Tensor<4>) -> Tensor<4> {
    let zero = base.clone().equal_elem(0.0);
    base.mask_fill(zero.clone(), 1.0)
        .powf(exponent)
        .mask_fill(zero, 0.0)
}

/// ELU with alpha 1, written so its gradient is finite for large inputs: `relu(x) +
/// exp(min(x, 0)) - 1`. (Burn's `elu` takes `exp(x)` on the positive side too, where a large
/// input overflows and its masked-out gradient, `0 * inf`, is NaN; their grid features in feet
/// reach such inputs.)
fn elu1<const R: usize>(x: Tensor<R>) -> Tensor<R> {
    relu(x.clone()) + x.clamp_max(0.0).exp() - 1.0
}

/// A trainable parameter drawn from `dist` (on the device's seeded generator).
fn drawn<const R: usize>(shape: [usize; R], dist: Distribution, dev: &Device) -> Param<Tensor<R>> {
    Param::from_tensor(Tensor::random(shape, dist, dev))
}

/// A trainable parameter of zeros.
fn zeros<const R: usize>(shape: [usize; R], dev: &Device) -> Param<Tensor<R>> {
    Param::from_tensor(Tensor::zeros(shape, dev))
}

/// PyTorch's default of `nn.Linear`, `nn.LSTM` and the like: U(-1/sqrt(fan), 1/sqrt(fan)).
fn torch_uniform(fan: usize) -> Distribution {
    let b = 1.0 / (fan as f64).sqrt();
    Distribution::Uniform(-b, b)
}

/// `nn.init.xavier_uniform_` for the given fans.
fn xavier_uniform(fan_in: usize, fan_out: usize) -> Distribution {
    let b = (6.0 / (fan_in + fan_out) as f64).sqrt();
    Distribution::Uniform(-b, b)
}

/// `nn.init.xavier_normal_` with `gain` for the given fans.
fn xavier_normal(fan_in: usize, fan_out: usize, gain: f64) -> Distribution {
    Distribution::Normal(0.0, gain * (2.0 / (fan_in + fan_out) as f64).sqrt())
}

/// A PyTorch `nn.Linear`: `y = x W^T + b` with `W` `[out, in]`.
#[derive(Module, Debug)]
pub struct TorchLinear {
    weight: Param<Tensor<2>>,
    bias: Param<Tensor<1>>,
}

impl TorchLinear {
    fn load(
        sd: &mut StateDict,
        prefix: &str,
        n_in: usize,
        n_out: usize,
        dev: &Device,
    ) -> Result<Self> {
        let w = sd.take(&format!("{prefix}.weight"), &[n_out, n_in])?;
        let b = sd.take(&format!("{prefix}.bias"), &[n_out])?;
        Ok(Self::from_values(w, b, n_in, n_out, dev))
    }

    /// PyTorch's default initialisation of `nn.Linear(n_in, n_out)`.
    fn init(n_in: usize, n_out: usize, dev: &Device) -> Self {
        Self {
            weight: drawn([n_out, n_in], torch_uniform(n_in), dev),
            bias: drawn([n_out], torch_uniform(n_in), dev),
        }
    }

    /// Xavier-normal weights with `gain` and zero biases (their output and risk embeddings).
    fn init_xavier_normal(n_in: usize, n_out: usize, gain: f64, dev: &Device) -> Self {
        Self {
            weight: drawn([n_out, n_in], xavier_normal(n_in, n_out, gain), dev),
            bias: zeros([n_out], dev),
        }
    }

    fn from_values(w: Vec<f32>, b: Vec<f32>, n_in: usize, n_out: usize, dev: &Device) -> Self {
        Self {
            weight: Param::from_tensor(Tensor::from_data(TensorData::new(w, [n_out, n_in]), dev)),
            bias: Param::from_tensor(Tensor::from_data(TensorData::new(b, [n_out]), dev)),
        }
    }

    /// Applies the layer to the last axis of `x`.
    pub fn forward<const R: usize>(&self, x: Tensor<R>) -> Tensor<R> {
        let dims = x.dims();
        let n_in = dims[R - 1];
        let rows = x.shape().num_elements() / n_in.max(1);
        let w = self.weight.val();
        let n_out = w.dims()[0];
        let y = rhp_kernels::dense::linear(
            x.reshape([rows, n_in]),
            w.transpose(),
            Some(self.bias.val()),
        );
        let mut out = dims;
        out[R - 1] = n_out;
        y.reshape(out)
    }
}

/// One tensor of their state dicts and the parameters it is made of, concatenated along the
/// first axis (their packed attention projections are three parameters here).
#[derive(Debug, Clone, PartialEq)]
pub struct StateDictEntry {
    /// The state-dict key.
    pub key: String,
    /// The tensor's shape in their layout.
    pub shape: Vec<usize>,
    /// The parameters, in order.
    pub parts: Vec<ParamId>,
}

fn entry<const R: usize>(out: &mut Vec<StateDictEntry>, key: String, parts: &[&Param<Tensor<R>>]) {
    let mut shape = parts[0].val().dims().to_vec();
    shape[0] = parts.iter().map(|p| p.val().dims()[0]).sum();
    out.push(StateDictEntry {
        key,
        shape,
        parts: parts.iter().map(|p| p.id).collect(),
    });
}

impl TorchLinear {
    fn entries(&self, prefix: &str, out: &mut Vec<StateDictEntry>) {
        entry(out, format!("{prefix}.weight"), &[&self.weight]);
        entry(out, format!("{prefix}.bias"), &[&self.bias]);
    }
}

/// A PyTorch `nn.LayerNorm` over the last axis (biased variance, eps 1e-5, affine).
#[derive(Module, Debug)]
pub struct TorchLayerNorm {
    weight: Param<Tensor<1>>,
    bias: Param<Tensor<1>>,
}

impl TorchLayerNorm {
    fn entries(&self, prefix: &str, out: &mut Vec<StateDictEntry>) {
        entry(out, format!("{prefix}.weight"), &[&self.weight]);
        entry(out, format!("{prefix}.bias"), &[&self.bias]);
    }

    fn init(dev: &Device) -> Self {
        Self {
            weight: Param::from_tensor(Tensor::ones([D], dev)),
            bias: zeros([D], dev),
        }
    }

    fn load(sd: &mut StateDict, prefix: &str, dev: &Device) -> Result<Self> {
        let w = sd.take(&format!("{prefix}.weight"), &[D])?;
        let b = sd.take(&format!("{prefix}.bias"), &[D])?;
        Ok(Self {
            weight: Param::from_tensor(Tensor::from_data(TensorData::new(w, [D]), dev)),
            bias: Param::from_tensor(Tensor::from_data(TensorData::new(b, [D]), dev)),
        })
    }

    fn forward<const R: usize>(&self, x: Tensor<R>) -> Tensor<R> {
        let mean = x.clone().mean_dim(R - 1);
        let centred = x - mean;
        let var = centred.clone().square().mean_dim(R - 1);
        let normed = centred / (var + LN_EPS).sqrt();
        let mut shape = [1usize; R];
        shape[R - 1] = D;
        normed * self.weight.val().reshape(shape) + self.bias.val().reshape(shape)
    }
}

/// Head-major multi-head attention over axis 1 of `[M, L, heads * width]` tensors:
/// head `h` uses columns `h * width .. (h + 1) * width` of q, k and v, and the heads are
/// concatenated back in order. `mask` (`[Lq, Lk]`, additive) blocks keys; `dropout` is the
/// probability of dropping an attention weight, applied in training only (an autodiff
/// device), as PyTorch's `nn.MultiheadAttention` does.
fn attend(
    q: Tensor<3>,
    k: Tensor<3>,
    v: Tensor<3>,
    heads: usize,
    scale: f64,
    mask: Option<Tensor<2>>,
    dropout: f64,
) -> Tensor<3> {
    let training_dropout = dropout > 0.0 && q.device().is_autodiff();
    if mask.is_none() && !training_dropout {
        // The fused core (composed itself off Flex); `min_float` only fills padded keys.
        return rhp_kernels::attention::attention(q, k, v, None, heads, scale as f32, f32::MIN);
    }
    let [m, lq, inner] = q.dims();
    let lk = k.dims()[1];
    let w = inner / heads;
    let split = |t: Tensor<3>, l: usize| t.reshape([m, l, heads, w]).swap_dims(1, 2);
    let (q, k, v) = (split(q, lq), split(k, lk), split(v, lk));
    let mut scores = q.matmul(k.swap_dims(2, 3)) * scale;
    if let Some(mask) = mask {
        scores = scores + mask.unsqueeze::<4>();
    }
    let mut weights = softmax(scores, 3);
    if training_dropout {
        let keep = 1.0 - dropout;
        let kept = weights.random_like(burn::tensor::Distribution::Bernoulli(keep));
        weights = weights * kept / keep;
    }
    weights.matmul(v).swap_dims(1, 2).reshape([m, lq, inner])
}

/// Their own attention projections: qff, kff, vff (64 -> 192) and ffn (192 -> 64).
#[derive(Module, Debug)]
pub struct Projections {
    q: TorchLinear,
    k: TorchLinear,
    v: TorchLinear,
    /// Unused by the encoder's spatial attention, used by the horizon attention.
    ffn: TorchLinear,
}

impl Projections {
    fn entries(&self, prefix: &str, out: &mut Vec<StateDictEntry>) {
        self.q.entries(&format!("{prefix}.qff"), out);
        self.k.entries(&format!("{prefix}.kff"), out);
        self.v.entries(&format!("{prefix}.vff"), out);
        self.ffn.entries(&format!("{prefix}.ffn"), out);
    }

    fn init(dev: &Device) -> Self {
        let inner = HEADS * HEAD_W;
        Self {
            q: TorchLinear::init(D, inner, dev),
            k: TorchLinear::init(D, inner, dev),
            v: TorchLinear::init(D, inner, dev),
            ffn: TorchLinear::init(inner, D, dev),
        }
    }

    fn load(sd: &mut StateDict, prefix: &str, dev: &Device) -> Result<Self> {
        let inner = HEADS * HEAD_W;
        Ok(Self {
            q: TorchLinear::load(sd, &format!("{prefix}.qff"), D, inner, dev)?,
            k: TorchLinear::load(sd, &format!("{prefix}.kff"), D, inner, dev)?,
            v: TorchLinear::load(sd, &format!("{prefix}.vff"), D, inner, dev)?,
            ffn: TorchLinear::load(sd, &format!("{prefix}.ffn"), inner, D, dev)?,
        })
    }
}

/// Their GLU: `A(x) * sigmoid(G(x))`, no nonlinearity on A.
#[derive(Module, Debug)]
pub struct Glu {
    activation: TorchLinear,
    gate: TorchLinear,
}

impl Glu {
    fn entries(&self, prefix: &str, out: &mut Vec<StateDictEntry>) {
        self.activation
            .entries(&format!("{prefix}.activation_layer"), out);
        self.gate.entries(&format!("{prefix}.gated_layer"), out);
    }

    fn init(dev: &Device) -> Self {
        let inner = HEADS * HEAD_W;
        Self {
            activation: TorchLinear::init(inner, D, dev),
            gate: TorchLinear::init(inner, D, dev),
        }
    }

    fn load(sd: &mut StateDict, prefix: &str, dev: &Device) -> Result<Self> {
        let inner = HEADS * HEAD_W;
        Ok(Self {
            activation: TorchLinear::load(
                sd,
                &format!("{prefix}.activation_layer"),
                inner,
                D,
                dev,
            )?,
            gate: TorchLinear::load(sd, &format!("{prefix}.gated_layer"), inner, D, dev)?,
        })
    }

    fn forward<const R: usize>(&self, x: Tensor<R>) -> Tensor<R> {
        self.activation.forward(x.clone()) * sigmoid(self.gate.forward(x))
    }
}

/// One encoder block: spatial attention over agents, GLU, Add&Norm, positional encoding,
/// temporal attention over steps, GLU, Add&Norm with the block input (the same LayerNorm).
#[derive(Module, Debug)]
pub struct EncoderBlock {
    spatial: Projections,
    first_glu: Glu,
    second_glu: Glu,
    pe: Param<Tensor<4>>,
    qt: TorchLinear,
    kt: TorchLinear,
    vt: TorchLinear,
    norm: TorchLayerNorm,
}

/// Their positional encoding `[1, 1, 16, 64]`: for even `i`, `sin(pos / 10000^(2i/64))` at
/// `i` and `cos(pos / 10000^(2(i+1)/64))` at `i + 1` (the exponent uses 2i, not i).
pub fn positional_encoding() -> Vec<f32> {
    let mut pe = vec![0f32; HISTORY_STEPS * D];
    for pos in 0..HISTORY_STEPS {
        for i in (0..D).step_by(2) {
            let p = pos as f64;
            pe[pos * D + i] = (p / 10000f64.powf(2.0 * i as f64 / D as f64)).sin() as f32;
            pe[pos * D + i + 1] = (p / 10000f64.powf(2.0 * (i + 1) as f64 / D as f64)).cos() as f32;
        }
    }
    pe
}

impl EncoderBlock {
    fn entries(&self, prefix: &str, out: &mut Vec<StateDictEntry>) {
        let p = |s: &str| format!("{prefix}.{s}");
        self.spatial.entries(&p("spatial"), out);
        self.first_glu.entries(&p("first_glu"), out);
        self.second_glu.entries(&p("second_glu"), out);
        entry(out, p("position_encoding.pe"), &[&self.pe]);
        self.qt.entries(&p("qt"), out);
        self.kt.entries(&p("kt"), out);
        self.vt.entries(&p("vt"), out);
        self.norm.entries(&p("addAndNorm.normalize"), out);
    }

    fn init(dev: &Device) -> Self {
        let inner = HEADS * HEAD_W;
        Self {
            spatial: Projections::init(dev),
            first_glu: Glu::init(dev),
            second_glu: Glu::init(dev),
            pe: constant(Tensor::from_data(
                TensorData::new(positional_encoding(), [1, 1, HISTORY_STEPS, D]),
                dev,
            )),
            qt: TorchLinear::init(D, inner, dev),
            kt: TorchLinear::init(D, inner, dev),
            vt: TorchLinear::init(D, inner, dev),
            norm: TorchLayerNorm::init(dev),
        }
    }

    fn load(sd: &mut StateDict, prefix: &str, dev: &Device) -> Result<Self> {
        let inner = HEADS * HEAD_W;
        let p = |s: &str| format!("{prefix}.{s}");
        let pe = sd.take(&p("position_encoding.pe"), &[1, 1, HISTORY_STEPS, D])?;
        Ok(Self {
            spatial: Projections::load(sd, &p("spatial"), dev)?,
            first_glu: Glu::load(sd, &p("first_glu"), dev)?,
            second_glu: Glu::load(sd, &p("second_glu"), dev)?,
            pe: constant(Tensor::from_data(
                TensorData::new(pe, [1, 1, HISTORY_STEPS, D]),
                dev,
            )),
            qt: TorchLinear::load(sd, &p("qt"), D, inner, dev)?,
            kt: TorchLinear::load(sd, &p("kt"), D, inner, dev)?,
            vt: TorchLinear::load(sd, &p("vt"), D, inner, dev)?,
            norm: TorchLayerNorm::load(sd, &p("addAndNorm.normalize"), dev)?,
        })
    }

    /// `[B, N, T, 64]` -> `[B, N, T, 64]`; no padding mask (padded agents are keys too).
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, n, t, _] = x.dims();
        let g = x.clone().swap_dims(1, 2); // [B, T, N, 64]
        let flat = |y: Tensor<4>, rows: usize, l: usize| y.reshape([rows, l, HEADS * HEAD_W]);
        let sp = &self.spatial;
        let s = attend(
            flat(sp.q.forward(g.clone()), b * t, n),
            flat(sp.k.forward(g.clone()), b * t, n),
            flat(sp.v.forward(g.clone()), b * t, n),
            HEADS,
            CUSTOM_SCALE,
            None,
            0.0,
        )
        .reshape([b, t, n, HEADS * HEAD_W]);
        let u = self.norm.forward(g + self.first_glu.forward(s));
        let u = u.swap_dims(1, 2) + self.pe.val().detach().narrow(2, 0, t);
        let tv = attend(
            flat(self.qt.forward(u.clone()), b * n, t),
            flat(self.kt.forward(u.clone()), b * n, t),
            flat(self.vt.forward(u), b * n, t),
            HEADS,
            CUSTOM_SCALE,
            None,
            0.0,
        )
        .reshape([b, n, t, HEADS * HEAD_W]);
        self.norm.forward(x + self.second_glu.forward(tv))
    }
}

/// A PyTorch `nn.LSTM` (1 layer, batch first, gates i, f, g, o, zero initial state).
#[derive(Module, Debug)]
pub struct TorchLstm {
    w_ih: Param<Tensor<2>>,
    w_hh: Param<Tensor<2>>,
    // Two biases as PyTorch keeps them: their sum is what the cell adds, but each is a
    // parameter of its own to Adam and to the gradient norm.
    b_ih: Param<Tensor<1>>,
    b_hh: Param<Tensor<1>>,
}

impl TorchLstm {
    fn entries(&self, out: &mut Vec<StateDictEntry>) {
        entry(out, "lstm.weight_ih_l0".into(), &[&self.w_ih]);
        entry(out, "lstm.weight_hh_l0".into(), &[&self.w_hh]);
        entry(out, "lstm.bias_ih_l0".into(), &[&self.b_ih]);
        entry(out, "lstm.bias_hh_l0".into(), &[&self.b_hh]);
    }

    fn init(n_in: usize, dev: &Device) -> Self {
        let g = 4 * D;
        Self {
            w_ih: drawn([g, n_in], torch_uniform(D), dev),
            w_hh: drawn([g, D], torch_uniform(D), dev),
            b_ih: drawn([g], torch_uniform(D), dev),
            b_hh: drawn([g], torch_uniform(D), dev),
        }
    }

    fn load(sd: &mut StateDict, n_in: usize, dev: &Device) -> Result<Self> {
        let g = 4 * D;
        let w_ih = sd.take("lstm.weight_ih_l0", &[g, n_in])?;
        let w_hh = sd.take("lstm.weight_hh_l0", &[g, D])?;
        let b_ih = sd.take("lstm.bias_ih_l0", &[g])?;
        let b_hh = sd.take("lstm.bias_hh_l0", &[g])?;
        let t2 = |v: Vec<f32>, s: [usize; 2]| {
            Param::from_tensor(Tensor::from_data(TensorData::new(v, s), dev))
        };
        let t1 = |v: Vec<f32>| Param::from_tensor(Tensor::from_data(TensorData::new(v, [g]), dev));
        Ok(Self {
            w_ih: t2(w_ih, [g, n_in]),
            w_hh: t2(w_hh, [g, D]),
            b_ih: t1(b_ih),
            b_hh: t1(b_hh),
        })
    }

    /// `[M, T, in]` -> all hidden states `[M, T, 64]`.
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [m, t, n_in] = x.dims();
        let dev = x.device();
        let xg = (x.reshape([m * t, n_in]).matmul(self.w_ih.val().transpose())
            + (self.b_ih.val() + self.b_hh.val()).unsqueeze::<2>())
        .reshape([m, t, 4 * D]);
        let w_hh = self.w_hh.val().transpose();
        let mut h = Tensor::<2>::zeros([m, D], &dev);
        let mut c = Tensor::<2>::zeros([m, D], &dev);
        let mut out = Vec::with_capacity(t);
        for s in 0..t {
            let g = xg.clone().narrow(1, s, 1).reshape([m, 4 * D]) + h.matmul(w_hh.clone());
            let gate = |i: usize| g.clone().narrow(1, i * D, D);
            let (i, f, gg, o) = (
                sigmoid(gate(0)),
                sigmoid(gate(1)),
                gate(2).tanh(),
                sigmoid(gate(3)),
            );
            c = f * c + i * gg;
            h = o * c.clone().tanh();
            out.push(h.clone().unsqueeze_dim::<3>(1));
        }
        Tensor::cat(out, 1)
    }
}

/// A PyTorch `nn.MultiheadAttention` (packed in_proj: rows 0..64 query, 64..128 key,
/// 128..192 value; 4 heads of 16, scale 1/4), batch-first here.
#[derive(Module, Debug)]
pub struct TorchMha {
    q: TorchLinear,
    k: TorchLinear,
    v: TorchLinear,
    out: TorchLinear,
}

impl TorchMha {
    fn entries(&self, prefix: &str, out: &mut Vec<StateDictEntry>) {
        entry(
            out,
            format!("{prefix}.in_proj_weight"),
            &[&self.q.weight, &self.k.weight, &self.v.weight],
        );
        entry(
            out,
            format!("{prefix}.in_proj_bias"),
            &[&self.q.bias, &self.k.bias, &self.v.bias],
        );
        self.out.entries(&format!("{prefix}.out_proj"), out);
    }

    /// `nn.MultiheadAttention`'s own initialisation: the packed in_proj Xavier-uniform over
    /// `[192, 64]`, zero in_proj and out_proj biases, out_proj weights as `nn.Linear`'s.
    fn init(dev: &Device) -> Self {
        let part = || TorchLinear {
            weight: drawn([D, D], xavier_uniform(D, 3 * D), dev),
            bias: zeros([D], dev),
        };
        Self {
            q: part(),
            k: part(),
            v: part(),
            out: TorchLinear {
                weight: drawn([D, D], torch_uniform(D), dev),
                bias: zeros([D], dev),
            },
        }
    }

    fn load(sd: &mut StateDict, prefix: &str, dev: &Device) -> Result<Self> {
        let w = sd.take(&format!("{prefix}.in_proj_weight"), &[3 * D, D])?;
        let b = sd.take(&format!("{prefix}.in_proj_bias"), &[3 * D])?;
        let part = |i: usize| {
            TorchLinear::from_values(
                w[i * D * D..(i + 1) * D * D].to_vec(),
                b[i * D..(i + 1) * D].to_vec(),
                D,
                D,
                dev,
            )
        };
        Ok(Self {
            q: part(0),
            k: part(1),
            v: part(2),
            out: TorchLinear::load(sd, &format!("{prefix}.out_proj"), D, D, dev)?,
        })
    }

    fn forward(
        &self,
        query: Tensor<3>,
        kv: Tensor<3>,
        mask: Option<Tensor<2>>,
        dropout: f64,
    ) -> Tensor<3> {
        let scale = 1.0 / ((D / HEADS) as f64).sqrt();
        let ctx = attend(
            self.q.forward(query),
            self.k.forward(kv.clone()),
            self.v.forward(kv),
            HEADS,
            scale,
            mask,
            dropout,
        );
        self.out.forward(ctx)
    }
}

/// A PyTorch `nn.TransformerDecoderLayer` (post-norm, ReLU, dropout 0).
#[derive(Module, Debug)]
pub struct TorchDecoderLayer {
    self_attn: TorchMha,
    cross_attn: TorchMha,
    linear1: TorchLinear,
    linear2: TorchLinear,
    norm1: TorchLayerNorm,
    norm2: TorchLayerNorm,
    norm3: TorchLayerNorm,
}

impl TorchDecoderLayer {
    fn entries(&self, prefix: &str, out: &mut Vec<StateDictEntry>) {
        let p = |s: &str| format!("{prefix}.{s}");
        self.self_attn.entries(&p("self_attn"), out);
        self.cross_attn.entries(&p("multihead_attn"), out);
        self.linear1.entries(&p("linear1"), out);
        self.linear2.entries(&p("linear2"), out);
        self.norm1.entries(&p("norm1"), out);
        self.norm2.entries(&p("norm2"), out);
        self.norm3.entries(&p("norm3"), out);
    }

    fn init(dev: &Device) -> Self {
        Self {
            self_attn: TorchMha::init(dev),
            cross_attn: TorchMha::init(dev),
            linear1: TorchLinear::init(D, D_FF, dev),
            linear2: TorchLinear::init(D_FF, D, dev),
            norm1: TorchLayerNorm::init(dev),
            norm2: TorchLayerNorm::init(dev),
            norm3: TorchLayerNorm::init(dev),
        }
    }

    fn load(sd: &mut StateDict, prefix: &str, dev: &Device) -> Result<Self> {
        let p = |s: &str| format!("{prefix}.{s}");
        Ok(Self {
            self_attn: TorchMha::load(sd, &p("self_attn"), dev)?,
            cross_attn: TorchMha::load(sd, &p("multihead_attn"), dev)?,
            linear1: TorchLinear::load(sd, &p("linear1"), D, D_FF, dev)?,
            linear2: TorchLinear::load(sd, &p("linear2"), D_FF, D, dev)?,
            norm1: TorchLayerNorm::load(sd, &p("norm1"), dev)?,
            norm2: TorchLayerNorm::load(sd, &p("norm2"), dev)?,
            norm3: TorchLayerNorm::load(sd, &p("norm3"), dev)?,
        })
    }

    fn forward(&self, x: Tensor<3>, memory: Tensor<3>, causal: Tensor<2>) -> Tensor<3> {
        let x = self
            .norm1
            .forward(x.clone() + self.self_attn.forward(x.clone(), x, Some(causal), 0.0));
        let x = self
            .norm2
            .forward(x.clone() + self.cross_attn.forward(x, memory, None, 0.0));
        let ff = self.linear2.forward(relu(self.linear1.forward(x.clone())));
        self.norm3.forward(x + ff)
    }
}

/// (d, t, beta_p, beta_t) of the objective field: highD's constants, or SHRP2's clamped
/// learned values.
// One per forward pass, never stored in bulk: the variants' size difference does not matter.
#[allow(clippy::large_enum_variant)]
enum FieldParams {
    Fixed([f64; 4]),
    Learned([Tensor<4>; 4]),
}

/// Their objective field (alpha = beta = 1) from the gaps and closing speeds `[B, J, M, 5]`.
fn objective(
    gx: &Tensor<4>,
    gy: &Tensor<4>,
    dvx: &Tensor<4>,
    dvy: &Tensor<4>,
    params: FieldParams,
) -> Tensor<4> {
    let v2 = dvx.clone().square() + dvy.clone().square();
    let moving = v2.clone().sqrt().not_equal_elem(0.0).float()
        * (gx.clone().square() + gy.clone().square())
            .greater_elem(0.0)
            .float();
    let cross = dvx.clone() * gy.clone() - dvy.clone() * gx.clone();
    let dm2 = cross.square() / (v2.clone() + 1e-4);
    let td = -(dvx.clone() * gx.clone() + dvy.clone() * gy.clone()) / (v2 + 1e-4);
    // Negative times (moving apart) become 1e4 s, as their clamp of the reciprocal does.
    let td = (td + 1e-4).recip().clamp_min(1e-4).recip();
    let (miss, time) = match params {
        FieldParams::Fixed([d, t, bp, bt]) => ((dm2 / d).powf_scalar(bp), (td / t).powf_scalar(bt)),
        FieldParams::Learned([d, t, bp, bt]) => {
            let shape = dm2.dims();
            (
                pow_like_torch(dm2 / d, bp.expand(shape)),
                pow_like_torch(td / t, bt.expand(shape)),
            )
        }
    };
    miss.neg().exp() * time.neg().exp() * moving
}

/// The configuration as a module constant: the dataset's, and the dropout of the risk
/// cross-attention (theirs: 0.3, in training only).
#[derive(Debug, Clone, Copy)]
struct Config {
    dataset: AuthorsDataset,
    risk_dropout: f64,
}

/// Their dropout on the risk cross-attention's weights.
pub const RISK_DROPOUT: f64 = 0.3;

/// The template sets and channels `dataset`'s network takes.
fn check_templates(dataset: AuthorsDataset, templates: &Templates) -> Result<()> {
    let want_sets = match dataset {
        AuthorsDataset::HighD => 2,
        AuthorsDataset::Shrp2 => 1,
    };
    if templates.sets != want_sets || templates.channels != dataset.template_channels() {
        return Err(Error::Input(format!(
            "{dataset} needs {want_sets} template set(s) of {} channels, got {} of {}",
            dataset.template_channels(),
            templates.sets,
            templates.channels
        )));
    }
    Ok(())
}

/// The whole network with the templates it was imported with.
#[derive(Module, Debug)]
pub struct AuthorsNet {
    #[module(skip)]
    config: Config,
    // Encoder.
    linear1: TorchLinear,
    lstm: TorchLstm,
    blocks: Vec<EncoderBlock>,
    // Coarse endpoint predictor.
    goal_pred: TorchLinear,
    // Decoder.
    queries: Param<Tensor<4>>,
    risk_para: Param<Tensor<1>>,
    risk_attn: TorchMha,
    decoder_layers: Vec<TorchDecoderLayer>,
    obs1: TorchLinear,
    obs2: TorchLinear,
    obs3: TorchLinear,
    mlp_prob: TorchLinear,
    prob_predictor: TorchLinear,
    risk_embed: TorchLinear,
    horizon_attn: Projections,
    /// `[sets, J, 5, channels]`, feet, (x, y, vx, vy[, psi]).
    templates: Param<Tensor<4>>,
}

/// The network's inputs for a batch (their loader's collate layout).
#[derive(Debug, Clone)]
pub struct AuthorsInput {
    /// `[B, N, 16, 13]` grid features (feet, (y, x) order).
    pub grid: Tensor<4>,
    /// `[B, N]` 1 for filled agent rows.
    pub adj: Tensor<2>,
    /// `[B]` template set per sample: highD's direction flag (1 = toward +x); 0 on SHRP2.
    pub direction: Tensor<1, Int>,
}

/// What the network returns.
#[derive(Debug, Clone)]
pub struct AuthorsOutput {
    /// `[B, 6, 25, 7]`: mu (2, ft), sigma (2, `exp(clip(raw, -1.609, 5))`), rho (clipped
    /// +-0.5), velocity (2, ft/s), in the grid's (y, x) order.
    pub trajectory: Tensor<4>,
    /// `[B, 6]` mode probabilities.
    pub probability: Tensor<2>,
    /// `[B, N, 5, 4]` coarse endpoints (m, (x, y, vx, vy), relative to the ego).
    pub endpoints: Tensor<4>,
    /// `[B, J, 5, 4]` directional subjective risk of every template (x right, x left, y up, y down).
    pub subjective_risk: Tensor<4>,
    /// `[B, J, 5, 4]` directional objective risk.
    pub objective_risk: Tensor<4>,
}

impl AuthorsNet {
    /// The network of the three state dicts and the templates, every key and shape checked
    /// (and no key left over).
    pub fn from_state_dicts(
        dataset: AuthorsDataset,
        mut encoder: StateDict,
        mut predictor: StateDict,
        mut decoder: StateDict,
        templates: &Templates,
        dev: &Device,
    ) -> Result<Self> {
        check_templates(dataset, templates)?;
        let e = &mut encoder;
        let linear1 = TorchLinear::load(e, "linear1", FEATURES, 32, dev)?;
        let lstm = TorchLstm::load(e, 32, dev)?;
        let blocks = (0..dataset.encoder_blocks())
            .map(|i| EncoderBlock::load(e, &format!("encoder_blocks.{i}"), dev))
            .collect::<Result<Vec<_>>>()?;
        let goal_pred = TorchLinear::load(
            &mut predictor,
            "goal_pred",
            HISTORY_STEPS * D,
            HORIZONS * 4,
            dev,
        )?;
        let g = &mut decoder;
        let q = g.take("Q", &[FUTURE_STEPS, 1, MODES, D])?;
        let risk_para = g.take("risk_para", &[11])?;
        let risk_attn = TorchMha::load(g, "risk_attn_layers", dev)?;
        let decoder_layers = (0..dataset.decoder_layers())
            .map(|i| TorchDecoderLayer::load(g, &format!("tx_decoder.{i}"), dev))
            .collect::<Result<Vec<_>>>()?;
        let obs = |g: &mut StateDict, i: usize, n_out: usize| {
            TorchLinear::load(
                g,
                &format!("output_model.observation_model.{i}"),
                D,
                n_out,
                dev,
            )
        };
        let (obs1, obs2, obs3) = (obs(g, 0, D)?, obs(g, 2, D)?, obs(g, 4, 7)?);
        let mlp_prob = TorchLinear::load(g, "mlp_prob", FUTURE_STEPS, 1, dev)?;
        let prob_predictor = TorchLinear::load(g, "prob_predictor", D, 1, dev)?;
        let risk_embed =
            TorchLinear::load(g, "riskembed1.0", dataset.risk_embedding_inputs(), D, dev)?;
        let horizon_attn = Projections::load(g, "transition_encode", dev)?;
        encoder.finish()?;
        predictor.finish()?;
        decoder.finish()?;
        let tshape = [templates.sets, templates.j, HORIZONS, templates.channels];
        Ok(Self {
            config: Config {
                dataset,
                risk_dropout: RISK_DROPOUT,
            },
            linear1,
            lstm,
            blocks,
            goal_pred,
            queries: Param::from_tensor(Tensor::from_data(
                TensorData::new(q, [FUTURE_STEPS, 1, MODES, D]),
                dev,
            )),
            risk_para: Param::from_tensor(Tensor::from_data(TensorData::new(risk_para, [11]), dev)),
            risk_attn,
            decoder_layers,
            obs1,
            obs2,
            obs3,
            mlp_prob,
            prob_predictor,
            risk_embed,
            horizon_attn,
            templates: constant(Tensor::from_data(
                TensorData::new(templates.values.clone(), tshape),
                dev,
            )),
        })
    }

    /// A freshly initialised network of `dataset` over `templates`, as their modules start
    /// (PyTorch's default initialisations, theirs where they set one: Xavier-uniform queries,
    /// Xavier-normal output and risk embedding with gain sqrt 2, zero risk-field offsets),
    /// drawn on the device's seeded generator.
    pub fn init(dataset: AuthorsDataset, templates: &Templates, dev: &Device) -> Result<Self> {
        check_templates(dataset, templates)?;
        let gain = std::f64::consts::SQRT_2;
        let tshape = [templates.sets, templates.j, HORIZONS, templates.channels];
        // Xavier fans of the 4-D [25, 1, 6, 64] queries: fan_in = 1 * 384, fan_out = 25 * 384.
        let receptive = MODES * D;
        Ok(Self {
            config: Config {
                dataset,
                risk_dropout: RISK_DROPOUT,
            },
            linear1: TorchLinear::init(FEATURES, 32, dev),
            lstm: TorchLstm::init(32, dev),
            blocks: (0..dataset.encoder_blocks())
                .map(|_| EncoderBlock::init(dev))
                .collect(),
            goal_pred: TorchLinear::init(HISTORY_STEPS * D, HORIZONS * 4, dev),
            queries: drawn(
                [FUTURE_STEPS, 1, MODES, D],
                xavier_uniform(receptive, FUTURE_STEPS * receptive),
                dev,
            ),
            risk_para: zeros([11], dev),
            risk_attn: TorchMha::init(dev),
            decoder_layers: (0..dataset.decoder_layers())
                .map(|_| TorchDecoderLayer::init(dev))
                .collect(),
            obs1: TorchLinear::init_xavier_normal(D, D, gain, dev),
            obs2: TorchLinear::init_xavier_normal(D, D, gain, dev),
            obs3: TorchLinear::init_xavier_normal(D, 7, gain, dev),
            mlp_prob: TorchLinear::init(FUTURE_STEPS, 1, dev),
            prob_predictor: TorchLinear::init(D, 1, dev),
            risk_embed: TorchLinear::init_xavier_normal(
                dataset.risk_embedding_inputs(),
                D,
                gain,
                dev,
            ),
            horizon_attn: Projections::init(dev),
            templates: constant(Tensor::from_data(
                TensorData::new(templates.values.clone(), tshape),
                dev,
            )),
        })
    }

    /// The same network with dropout `p` on the risk cross-attention's weights in training
    /// (theirs: [`RISK_DROPOUT`]; 0 for the step-for-step comparison with PyTorch).
    pub fn with_risk_dropout(mut self, p: f64) -> Self {
        self.config.risk_dropout = p;
        self
    }

    /// The dropout of the risk cross-attention's weights in training.
    pub fn risk_dropout(&self) -> f64 {
        self.config.risk_dropout
    }

    /// The parameters of each of their three modules, the groups their training clips
    /// separately: encoder (`_gda.tar`), coarse endpoint predictor (`_f.tar`), risk profiler
    /// and decoder (`_g.tar`).
    pub fn clip_groups(&self) -> [HashSet<ParamId>; 3] {
        self.state_dict_layout()
            .map(|entries| entries.into_iter().flat_map(|e| e.parts).collect())
    }

    /// Where each tensor of their three state dicts (`_gda`, `_f`, `_g`, in that order) is
    /// in this network: the key, their shape and the parameters it is made of.
    pub fn state_dict_layout(&self) -> [Vec<StateDictEntry>; 3] {
        let mut encoder = Vec::new();
        self.linear1.entries("linear1", &mut encoder);
        self.lstm.entries(&mut encoder);
        for (i, b) in self.blocks.iter().enumerate() {
            b.entries(&format!("encoder_blocks.{i}"), &mut encoder);
        }
        let mut predictor = Vec::new();
        self.goal_pred.entries("goal_pred", &mut predictor);
        let mut d = Vec::new();
        entry(&mut d, "Q".into(), &[&self.queries]);
        entry(&mut d, "risk_para".into(), &[&self.risk_para]);
        self.risk_attn.entries("risk_attn_layers", &mut d);
        for (i, l) in self.decoder_layers.iter().enumerate() {
            l.entries(&format!("tx_decoder.{i}"), &mut d);
        }
        let obs = "output_model.observation_model";
        self.obs1.entries(&format!("{obs}.0"), &mut d);
        self.obs2.entries(&format!("{obs}.2"), &mut d);
        self.obs3.entries(&format!("{obs}.4"), &mut d);
        self.mlp_prob.entries("mlp_prob", &mut d);
        self.prob_predictor.entries("prob_predictor", &mut d);
        self.risk_embed.entries("riskembed1.0", &mut d);
        self.horizon_attn.entries("transition_encode", &mut d);
        [encoder, predictor, d]
    }

    /// The configuration.
    pub fn dataset(&self) -> AuthorsDataset {
        self.config.dataset
    }

    /// Intentions per template set.
    pub fn intentions(&self) -> usize {
        self.templates.val().dims()[1]
    }

    /// The encoder: `[B, N, 16, 13]` -> `[B, N, 16, 64]` (adj is not used: no padding mask).
    pub fn encode(&self, grid: Tensor<4>) -> Tensor<4> {
        let [b, n, t, f] = grid.dims();
        let x = elu1(self.linear1.forward(grid.reshape([b * n, t, f])));
        let mut h = self.lstm.forward(x).reshape([b, n, t, D]);
        for block in &self.blocks {
            h = block.forward(h);
        }
        h
    }

    /// The coarse endpoint predictor: `[B, N, 5, 4]` in metres, (x, y, vx, vy), zero on
    /// padded rows.
    pub fn endpoints(&self, grid: Tensor<4>, adj: Tensor<2>, values: Tensor<4>) -> Tensor<4> {
        let [b, n, t, _] = values.dims();
        let o = self
            .goal_pred
            .forward(values.reshape([b, n, t * D]))
            .reshape([b, n, HORIZONS, 4]);
        let last = grid.dims()[2] - 1;
        let rel = grid.narrow(2, last, 1).narrow(3, 9, 2); // [B, N, 1, 2] (y, x) ft
        let [sx, sy, svx, svy] = self.config.dataset.endpoint_scale();
        let col = |i: usize| o.clone().narrow(3, i, 1);
        let x = col(0) * sx + rel.clone().narrow(3, 1, 1) * FT;
        let y = col(1) * sy + rel.narrow(3, 0, 1) * FT;
        let mask = adj.reshape([b, n, 1, 1]);
        Tensor::cat(vec![x, y, col(2) * svx, col(3) * svy], 3) * mask
    }

    /// The directional future risk of every template against the neighbours' coarse
    /// endpoints: (subjective, objective), each `[B, J, 5, 4]`; and the selected templates
    /// `[B, J, 5, C]` (ft).
    fn risk(
        &self,
        direction: Tensor<1, Int>,
        endpoints: Tensor<4>,
        grid: Tensor<4>,
    ) -> (Tensor<4>, Tensor<4>, Tensor<4>) {
        let ds = self.config.dataset;
        let [b, n, _, _] = endpoints.dims();
        let m = n - 1;
        let all = self.templates.val().detach();
        let [_, j, _, c] = all.dims();
        let e = match ds {
            AuthorsDataset::HighD => all.select(0, direction),
            AuthorsDataset::Shrp2 => all.expand([b, j, HORIZONS, c]),
        };
        let ec = |i: usize| e.clone().narrow(3, i, 1).reshape([b, j, 1, HORIZONS]) * FT;
        let (ex, ey, evx, evy) = (ec(0), ec(1), ec(2), ec(3));
        let nb = endpoints.narrow(1, 1, m); // [B, M, 5, 4]
        let fc = |i: usize| nb.clone().narrow(3, i, 1).reshape([b, 1, m, HORIZONS]);
        let (fx, fy, fvx, fvy) = (fc(0), fc(1), fc(2), fc(3));
        let dims0 = grid.clone().narrow(2, 0, 1).narrow(3, 5, 2); // [B, N, 1, 2] at step 0
        let ed = |i: usize| {
            dims0
                .clone()
                .narrow(1, 0, 1)
                .narrow(3, i, 1)
                .reshape([b, 1, 1, 1])
                * FT
        };
        let fd = |i: usize| {
            dims0
                .clone()
                .narrow(1, 1, m)
                .narrow(3, i, 1)
                .reshape([b, 1, m, 1])
                * FT
        };
        let (el, ew) = (ed(0), ed(1));
        let fl = match ds {
            // SHRP2 overwrites every neighbour's length with 2 m.
            AuthorsDataset::Shrp2 => fd(0).zeros_like() + 2.0,
            AuthorsDataset::HighD => fd(0),
        };
        let fw = fd(1);
        let eps = 1e-2;
        let gap = |d: Tensor<4>, size: Tensor<4>| {
            (d.clone().abs() - size * 0.5).clamp_min(0.0) * d.clone() / (d.abs() + eps)
        };
        let gx = gap(ex - fx.clone(), el + fl);
        let gy = gap(ey - fy, ew + fw);
        let norm = (gx.clone().square() + gy.clone().square() + 1e-8).sqrt();
        let cos = (gx.clone() / norm.clone()).abs();
        let sin = (gy.clone() / norm).abs() * 5.0;
        let right = gx.clone().greater_elem(0.0).float();
        let up = gy.clone().greater_elem(0.0).float();
        let sign_x = gx.clone() / (gx.clone().abs() + eps);
        let sign_y = gy.clone() / (gy.clone().abs() + eps);
        let dvx = -(evx.clone() - fvx) * sign_x;
        let dvy = match ds {
            AuthorsDataset::HighD => -(evy.clone() - fvy) * sign_y,
            // With psi = 0 their SHRP2 closing speed keeps only the neighbour's vy.
            AuthorsDataset::Shrp2 => fvy * sign_y,
        };
        let speed_x = evx.abs();
        let present = fx.not_equal_elem(0.0).float();
        let (s, o) = match ds {
            AuthorsDataset::HighD => {
                let shape = gx.dims();
                let bx = (speed_x.clone() * 0.04 + 2.0).expand(shape);
                let sx = pow_like_torch((gx.clone() / speed_x.clone()).abs(), bx);
                let sy = (gy.clone() / (speed_x * 0.03)).abs().powf_scalar(5.5);
                let s = (-(sx) - sy).exp() * present.clone();
                (
                    s,
                    objective(
                        &gx,
                        &gy,
                        &dvx,
                        &dvy,
                        FieldParams::Fixed([1.0, 2.0, 5.0, 3.0]),
                    ),
                )
            }
            AuthorsDataset::Shrp2 => {
                let p = self.risk_para.val();
                let pi = |i: usize| p.clone().narrow(0, i, 1).reshape([1, 1, 1, 1]);
                let speed_y = evy.abs();
                let gxs = (speed_x.clone() * (pi(0) + 1.5) + pi(1) + 2.0).clamp_min(1.0);
                let gys = (speed_y * (pi(2) + 1.5) + pi(3) + 1.0).clamp_min(1.0);
                let bx = (speed_x * (pi(4) + 0.04) + pi(5) + 2.0).clamp_min(1.0);
                let by = (pi(6) + 5.5).clamp_min(1.0);
                let shape = gx.dims();
                let sx = pow_like_torch((gx.clone() / gxs).abs(), bx.expand(shape));
                let sy = pow_like_torch((gy.clone() / gys).abs(), by.expand(shape));
                let s = (-(sx) - sy).exp() * present.clone();
                let learned = [
                    (pi(7) + 5.0).clamp_min(1.0),
                    (pi(8) + 7.5).clamp_min(1.0),
                    (pi(9) + 5.0).clamp_min(1.0),
                    (pi(10) + 3.0).clamp_min(1.0),
                ];
                (
                    s,
                    objective(&gx, &gy, &dvx, &dvy, FieldParams::Learned(learned)),
                )
            }
        };
        let o = o * present;
        let directional = |r: Tensor<4>| {
            let rx = r.clone() * cos.clone();
            let ry = r * sin.clone();
            let sum = |t: Tensor<4>| t.sum_dim(2).reshape([b, j, HORIZONS, 1]);
            Tensor::cat(
                vec![
                    sum(rx.clone() * right.clone()),
                    sum(rx * (right.clone().neg() + 1.0)),
                    sum(ry.clone() * up.clone()),
                    sum(ry * (up.clone().neg() + 1.0)),
                ],
                3,
            )
        };
        (directional(s), directional(o), e)
    }

    /// The decoder: `[B, 6, 25, 7]` trajectories and `[B, 6]` probabilities from the ego's
    /// encoding `[B, 16, 64]` and the risk profile `[B, J, 64]`.
    fn decode(&self, ego: Tensor<3>, profile: Tensor<3>) -> (Tensor<4>, Tensor<2>) {
        let [b, t_hist, _] = ego.dims();
        let j = profile.dims()[1];
        let dev = ego.device();
        // Batch index b * 6 + k, as their repeat of each sample over the modes.
        let per_mode = |x: Tensor<3>, l: usize| {
            x.unsqueeze_dim::<4>(1)
                .expand([b, MODES, l, D])
                .reshape([b * MODES, l, D])
        };
        let memory = per_mode(profile, j);
        let context = per_mode(ego, t_hist);
        let mut out = self
            .queries
            .val()
            .reshape([FUTURE_STEPS, MODES, D])
            .swap_dims(0, 1)
            .unsqueeze_dim::<4>(0)
            .expand([b, MODES, FUTURE_STEPS, D])
            .reshape([b * MODES, FUTURE_STEPS, D]);
        // PyTorch's boolean causal mask as an additive one: -inf above the diagonal.
        let causal: Vec<f32> = (0..FUTURE_STEPS * FUTURE_STEPS)
            .map(|i| {
                if i % FUTURE_STEPS > i / FUTURE_STEPS {
                    f32::NEG_INFINITY
                } else {
                    0.0
                }
            })
            .collect();
        let causal =
            Tensor::<2>::from_data(TensorData::new(causal, [FUTURE_STEPS, FUTURE_STEPS]), &dev);
        for layer in &self.decoder_layers {
            out = out.clone()
                + self
                    .risk_attn
                    .forward(out, memory.clone(), None, self.config.risk_dropout);
            out = layer.forward(out, context.clone(), causal.clone());
        }
        let raw = self
            .obs3
            .forward(relu(
                self.obs2.forward(relu(self.obs1.forward(out.clone()))),
            ))
            .reshape([b, MODES, FUTURE_STEPS, 7]);
        let part = |i: usize, w: usize| raw.clone().narrow(3, i, w);
        let traj = Tensor::cat(
            vec![
                part(0, 2),
                part(2, 2).clamp(-1.609, 5.0).exp(),
                part(4, 1).clamp(-0.5, 0.5),
                part(5, 2),
            ],
            3,
        );
        let h = out.reshape([b, MODES, FUTURE_STEPS, D]).swap_dims(2, 3); // [B, 6, 64, 25]
        let per_mode_logit = self
            .prob_predictor
            .forward(self.mlp_prob.forward(h).reshape([b, MODES, D]))
            .reshape([b, MODES]);
        (traj, softmax(per_mode_logit, 1))
    }

    /// The whole network, in the order of their evaluation.
    pub fn forward(&self, input: &AuthorsInput) -> AuthorsOutput {
        let ds = self.config.dataset;
        let values = self.encode(input.grid.clone());
        let endpoints = self.endpoints(input.grid.clone(), input.adj.clone(), values.clone());
        // The decoder reads the coarse endpoints detached: the predictor learns from its own
        // loss alone (their `foe_goal.detach()`).
        let (s, o, e) = self.risk(
            input.direction.clone(),
            endpoints.clone().detach(),
            input.grid.clone(),
        );
        let [b, j, h, c] = e.dims();
        let scale = Tensor::<1>::from_data(
            TensorData::new(ds.template_scale().to_vec(), [c]),
            &e.device(),
        );
        let e_norm = e / scale.reshape([1, 1, 1, c]);
        let features = Tensor::cat(vec![s.clone(), o.clone(), e_norm], 3);
        let r = self.risk_embed.forward(features); // [B, J, 5, 64]
        let ha = &self.horizon_attn;
        let inner = HEADS * HEAD_W;
        let q =
            ha.q.forward(r.clone().narrow(2, 0, 1))
                .reshape([b * j, 1, inner]);
        let k = ha.k.forward(r.clone()).reshape([b * j, h, inner]);
        let v = ha.v.forward(r).reshape([b * j, h, inner]);
        let profile = ha
            .ffn
            .forward(attend(q, k, v, HEADS, CUSTOM_SCALE, None, 0.0))
            .reshape([b, j, D]);
        let t = values.dims()[2];
        let ego = values.narrow(1, 0, 1).reshape([b, t, D]);
        let (trajectory, probability) = self.decode(ego, profile);
        AuthorsOutput {
            trajectory,
            probability,
            endpoints,
            subjective_risk: s,
            objective_risk: o,
        }
    }
}
