//! Building blocks shared by the model's parts and the baselines: folded dense products,
//! multi-head attention with a single-query fast path, the attention + GLU block and the LSTM
//! over an embedding, each on the fused CPU kernels where they apply and composed otherwise.
//!
//! This file is the model's one seam to the fused kernels (`crate::fused`): the other rooms of
//! the model and the baselines call the operations below, never a kernel by name. Whether a
//! kernel runs is decided in one place, `rhp_kernels::on_fused_path` (the `Kernels` setting, the
//! `fused` feature, the backend), and every kernel has a composed twin it is tested against.
use burn::config::Config;
use burn::module::Module;
use burn::nn::attention::{MhaInput, MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig, Lstm};
use burn::prelude::*;
use burn::tensor::activation::relu;

pub use rhp_kernels::activation::gelu;
/// `x W + b` for `x` [R, D]: one fused operation on Flex.
pub use rhp_kernels::dense::linear;
pub use rhp_kernels::in_pool_on_flex;
/// The LSTM recurrence over per-step input projections (`None` where the kernel does not apply).
pub use rhp_kernels::lstm::recurrence as fused_lstm_recurrence;
pub use rhp_kernels::norm::{add_norm, layer_norm};
pub use rhp_kernels::slice::narrow;

/// The subjective and objective endpoint risks of every intention [J, 5, 4] against every
/// neighbour's endpoints [B, N, 5, 4] (masked by `valid` [B, N, 5]), summed over the
/// neighbours: [B, J, 5, 2]; `field` holds the eight parameters. Fused on Flex, composed
/// otherwise.
pub fn endpoint_risk_totals(
    field: &Tensor<1>,
    intentions: &Tensor<3>,
    nbr: &Tensor<4>,
    valid: &Tensor<3, Bool>,
) -> Tensor<4> {
    rhp_kernels::risk::endpoint_risk(field, intentions, nbr, valid)
        .unwrap_or_else(|| rhp_kernels::risk::endpoint_risk_composed(field, intentions, nbr, valid))
}

/// [`endpoint_risk_totals`] split into front / rear / left / right along each intention's
/// axes, per field: [B, J, 5, 8] (composed: the fused kernel sums totals only).
pub fn endpoint_risk_directional(
    field: &Tensor<1>,
    intentions: &Tensor<3>,
    nbr: &Tensor<4>,
    valid: &Tensor<3, Bool>,
) -> Tensor<4> {
    rhp_kernels::risk::endpoint_risk_directional(field, intentions, nbr, valid)
}

/// `layer.forward(x)` as one `[rows, D_in] x [D_in, D_out]` product over all leading axes.
///
/// Burn's `linear` keeps a batched product of one small matrix per leading index whenever the
/// second-to-last axis is a multiple of 32 or folding it would make the product "less square"
/// (e.g. `[1152, 16, 64]` or `[128, 100, 5, 6]` inputs): thousands of tiny products, each
/// paying the matmul kernel's set-up, forward and backward. Folding is always right here: the
/// weight is shared by every row. On Flex the product and the bias are one fused operation
/// ([`rhp_kernels::dense::linear`]).
pub fn dense<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    dense_then(layer, x, false)
}

/// `relu(layer.forward(x))`, as [`dense`] with the ReLU fused into the product on Flex
/// ([`rhp_kernels::dense::linear_relu`]).
pub fn dense_relu<const D: usize>(layer: &Linear, x: Tensor<D>) -> Tensor<D> {
    dense_then(layer, x, true)
}

/// [`dense`], then the ReLU where `relu`, on `x` folded to `[rows, D_in]` over all its leading
/// axes and unfolded back.
fn dense_then<const D: usize>(layer: &Linear, x: Tensor<D>, relu: bool) -> Tensor<D> {
    let mut dims = x.dims();
    let d_in = dims[D - 1];
    let rows = x.reshape([dims[..D - 1].iter().product::<usize>(), d_in]);
    let (weight, bias) = (layer.weight.val(), layer.bias.as_ref().map(|b| b.val()));
    let y = if relu {
        rhp_kernels::dense::linear_relu(rows, weight, bias)
    } else {
        rhp_kernels::dense::linear(rows, weight, bias)
    };
    dims[D - 1] = y.dims()[1];
    y.reshape(dims)
}

/// `attn.forward(MhaInput::new(query, key, value).mask_pad(pad)).context`, the same maths with
/// the projections as [`dense`] products and, without attention dropout or quiet softmax, the
/// core as [`rhp_kernels::attention::attention`] (one fused operation on Flex).
pub fn mha(
    attn: &MultiHeadAttention,
    query: Tensor<3>,
    key: Tensor<3>,
    value: Tensor<3>,
    pad: Option<Tensor<2, Bool>>,
) -> Tensor<3> {
    if attn.dropout.prob != 0.0 || attn.quiet_softmax {
        let input = MhaInput::new(query, key, value);
        let input = match pad {
            Some(pad) => input.mask_pad(pad),
            None => input,
        };
        return attn.forward(input).context;
    }
    let ctx = rhp_kernels::attention::attention(
        dense(&attn.query, query),
        dense(&attn.key, key),
        dense(&attn.value, value),
        pad,
        attn.n_heads,
        1.0 / (attn.d_k as f32).sqrt(),
        attn.min_float as f32,
    );
    dense(&attn.output, ctx)
}

/// The epsilon of every LayerNorm in the model (Burn's default), set where each is built and
/// passed to the fused residual norms ([`rhp_kernels::norm`]; Burn's `LayerNorm` keeps it
/// private).
pub const LAYER_NORM_EPS: f64 = 1e-5;

/// Configuration of one attention + GLU + residual LayerNorm block.
#[derive(Config, Debug)]
pub struct AttnGluConfig {
    /// Hidden size.
    pub d_model: usize,
    /// Heads.
    pub n_heads: usize,
    /// Attention dropout.
    #[config(default = 0.0)]
    pub dropout: f64,
}

impl AttnGluConfig {
    /// Builds the block.
    pub fn init(&self, device: &Device) -> AttnGlu {
        AttnGlu {
            attn: MultiHeadAttentionConfig::new(self.d_model, self.n_heads)
                .with_dropout(self.dropout)
                .init(device),
            gate: LinearConfig::new(self.d_model, 2 * self.d_model).init(device),
            norm: LayerNormConfig::new(self.d_model)
                .with_epsilon(LAYER_NORM_EPS)
                .init(device),
        }
    }
}

/// Multi-head self-attention, then a GLU, then a residual connection and LayerNorm.
#[derive(Module, Debug)]
pub struct AttnGlu {
    /// Self-attention.
    pub attn: MultiHeadAttention,
    /// Linear layer feeding the GLU (D -> 2D).
    pub gate: Linear,
    /// Residual LayerNorm.
    pub norm: LayerNorm,
}

impl AttnGlu {
    /// `x` [S, L, D] with `pad` [S, L] (true = missing, never attended to).
    pub fn forward(&self, x: Tensor<3>, pad: Tensor<2, Bool>) -> Tensor<3> {
        let att = mha(&self.attn, x.clone(), x.clone(), x.clone(), Some(pad));
        rhp_kernels::norm::glu_add_norm(x, dense(&self.gate, att), &self.norm, LAYER_NORM_EPS)
    }
}

/// `lstm(relu(embed(x)))` for `x` [R, T, F] -> hidden states [R, T, H], the same maths as
/// `lstm.forward(relu(embed.forward(x)), None)` (zero initial state, sigmoid gates, tanh cell
/// and hidden activations, no clipping) in far fewer and larger tensor operations.
///
/// Burn's `Lstm::forward` runs eight `[R, D] x [D, H]` products per step and slices every step
/// out of (and assigns it back into) the full `[R, T, *]` tensors, whose backward passes each
/// allocate a zero tensor of the full size. Here the four gates' weights are concatenated
/// ([`lstm_weights`]). On Flex, the embedding and the input projections of all steps are two
/// large products and the recurrence is one fused operation ([`rhp_kernels::lstm`]); elsewhere
/// [`lstm_steps`] composes it step by step.
pub fn lstm_over_embedding(embed: &Linear, lstm: &Lstm, x: Tensor<3>) -> Tensor<3> {
    let [r, t, f] = x.dims();
    let (w_x, w_h, bias) = lstm_weights(lstm);
    if rhp_kernels::on_fused_path(&x) {
        let h = lstm.d_hidden;
        // Step-major rows ([T, R]) for the recurrence: in the model `x` is the (untracked)
        // input, so the reordering copies F values a row and costs nothing backward.
        let steps = x.clone().swap_dims(0, 1).reshape([t * r, f]);
        let xe = dense_relu(embed, steps);
        let zx = rhp_kernels::dense::linear(xe, w_x.clone(), bias.clone());
        if let Some(hidden) = rhp_kernels::lstm::recurrence(&zx.reshape([t, r, 4 * h]), &w_h) {
            return hidden;
        }
    }
    lstm_steps(embed, w_x, w_h, bias, x)
}

/// The LSTM's gate weights concatenated in the order input, forget, output, cell candidate:
/// input weights [D, 4H], recurrent weights [H, 4H], and the summed biases [4H] where there are
/// any.
pub fn lstm_weights(lstm: &Lstm) -> (Tensor<2>, Tensor<2>, Option<Tensor<1>>) {
    let forget = lstm
        .forget_gate
        .as_ref()
        .expect("the encoder's LSTM has a forget gate");
    // Gate order i, f, o (sigmoid), then the cell candidate g (tanh): one sigmoid over 3H.
    let gates = [&lstm.input_gate, forget, &lstm.output_gate, &lstm.cell_gate];
    let w_x = Tensor::cat(
        gates
            .iter()
            .map(|g| g.input_transform.weight.val())
            .collect(),
        1,
    );
    let w_h = Tensor::cat(
        gates
            .iter()
            .map(|g| g.hidden_transform.weight.val())
            .collect(),
        1,
    );
    let bias_of = |l: &Linear| l.bias.as_ref().map(|p| p.val());
    let biases: Vec<Tensor<1>> = gates
        .iter()
        .filter_map(
            |g| match (bias_of(&g.input_transform), bias_of(&g.hidden_transform)) {
                (Some(a), Some(b)) => Some(a + b),
                (Some(a), None) | (None, Some(a)) => Some(a),
                (None, None) => None,
            },
        )
        .collect();
    let bias = (biases.len() == 4).then(|| Tensor::cat(biases, 0));
    (w_x, w_h, bias)
}

/// `lstm(relu(embed(x)))` composed from Burn's operations step by step, from the weights of
/// [`lstm_weights`]: one `[x_t, h_{t-1}] [w_x; w_h]` product per step, the steps taken from the
/// input before it is tracked (the embedding applied per step), the hidden states stacked once
/// at the end.
pub fn lstm_steps(
    embed: &Linear,
    w_x: Tensor<2>,
    w_h: Tensor<2>,
    bias: Option<Tensor<1>>,
    x: Tensor<3>,
) -> Tensor<3> {
    let [r, t, f] = x.dims();
    let h = w_h.dims()[0];
    let w = Tensor::cat(vec![w_x.clone(), w_h], 0); // [D + H, 4H]
    let mut hidden: Option<Tensor<2>> = None;
    let mut cell: Option<Tensor<2>> = None;
    let mut outputs = Vec::with_capacity(t);
    for s in 0..t {
        // `x` is an input (not tracked): slicing it costs nothing in the backward pass.
        let xs = x.clone().narrow(1, s, 1).reshape([r, f]);
        let xs = relu(embed.forward(xs));
        // At t = 0 the state is zero: its products vanish, so only the input part is computed.
        let z = match &hidden {
            None => xs.matmul(w_x.clone()),
            Some(hp) => Tensor::cat(vec![xs, hp.clone()], 1).matmul(w.clone()),
        };
        let z = match &bias {
            Some(bias) => z + bias.clone().unsqueeze_dim::<2>(0),
            None => z,
        };
        let ifo = burn::tensor::activation::sigmoid(z.clone().narrow(1, 0, 3 * h));
        let g = z.narrow(1, 3 * h, h).tanh();
        let i = ifo.clone().narrow(1, 0, h);
        let o = ifo.clone().narrow(1, 2 * h, h);
        let c = match cell {
            None => i * g,
            Some(cp) => ifo.narrow(1, h, h) * cp + i * g,
        };
        let hs = o * c.clone().tanh();
        outputs.push(hs.clone());
        hidden = Some(hs);
        cell = Some(c);
    }
    Tensor::stack(outputs, 1)
}

/// `attn` with a single query per sequence: `query` [S, 1, D] over `kv` [S, L, D] (keys and
/// values) -> (context [S, 1, D], attention weights [S, L, H]), the same maths as
/// `attn.forward(MhaInput::new(query, kv.clone(), kv))` (whose weights are [S, H, 1, L]).
///
/// With one query per sequence the key and value projections of the L tokens need not be
/// computed: per head h, `(kv_l W_k + b_k)_h . q_h = kv_l . (W_k,h q_h) + b_k,h . q_h`, and
/// `sum_l w_lh (kv_l W_v + b_v)_h = (sum_l w_lh kv_l) W_v,h + (sum_l w_lh) b_v,h`. This turns
/// the two [S * L, D] x [D, D] projections into products of the size of one query.
pub fn attend_one(
    attn: &MultiHeadAttention,
    query: Tensor<3>,
    kv: Tensor<3>,
) -> (Tensor<3>, Tensor<3>) {
    attend_one_with(attn, query, kv, true)
}

/// [`attend_one`] with `bias` [S, L] added to every head's scores (after their scaling),
/// before the softmax. Composed from Burn's operations (the fused kernel has no bias).
pub fn attend_one_biased(
    attn: &MultiHeadAttention,
    query: Tensor<3>,
    kv: Tensor<3>,
    bias: Tensor<2>,
) -> (Tensor<3>, Tensor<3>) {
    attend_one_inner(attn, query, kv, false, Some(bias))
}

/// [`attend_one`], through the fused kernel on Flex where `fusable` and the attention has no
/// dropout and a plain softmax, composed from Burn's operations otherwise.
pub(super) fn attend_one_with(
    attn: &MultiHeadAttention,
    query: Tensor<3>,
    kv: Tensor<3>,
    fusable: bool,
) -> (Tensor<3>, Tensor<3>) {
    attend_one_inner(attn, query, kv, fusable, None)
}

fn attend_one_inner(
    attn: &MultiHeadAttention,
    query: Tensor<3>,
    kv: Tensor<3>,
    fusable: bool,
    bias: Option<Tensor<2>>,
) -> (Tensor<3>, Tensor<3>) {
    let [s, _, d] = kv.dims();
    let (h, dk) = (attn.n_heads, attn.d_k);
    let l = kv.dims()[1];
    let q = dense(&attn.query, query).reshape([s, h, dk]);
    let wk = attn.key.weight.val().reshape([d, h, dk]).swap_dims(0, 1); // [H, D, dk]
    let scale = 1.0 / (dk as f32).sqrt();
    let fused = fusable && attn.dropout.prob == 0.0 && !attn.quiet_softmax;
    // u[s, h, :] = W_k,h q_h: [H, D, dk] x [H, dk, S] -> [H, D, S] -> [S, H, D]. The key
    // bias adds b_k,h . q_h to every token's score of a head, which the softmax cancels: the
    // fused path leaves it out, the composed one keeps the literal maths.
    let u = wk.matmul(q.clone().permute([1, 2, 0])).permute([2, 0, 1]);
    let fused = fused
        .then(|| rhp_kernels::single_query::pooled_and_weights(&u, &kv, scale))
        .flatten();
    let (weights, pooled) = match fused {
        Some(out) => {
            let pooled = narrow(out.clone(), 2, 0, d); // [S, H, D]
            (narrow(out, 2, d, l).swap_dims(1, 2), pooled)
        }
        None => {
            let mut scores = kv.clone().matmul(u.swap_dims(1, 2)); // [S, L, H]
            if let Some(bk) = &attn.key.bias {
                let qb = (q * bk.val().reshape([1, h, dk]))
                    .sum_dim(2)
                    .reshape([s, 1, h]);
                scores = scores + qb;
            }
            let scores = scores.mul_scalar(scale);
            let scores = match bias {
                Some(bias) => scores + bias.reshape([s, l, 1]),
                None => scores,
            };
            let weights = if attn.quiet_softmax {
                burn::tensor::activation::quiet_softmax(scores, 1)
            } else {
                burn::tensor::activation::softmax(scores, 1)
            };
            let weights = attn.dropout.forward(weights);
            // Weighted sums of the raw tokens per head [S, H, D].
            let pooled = weights.clone().swap_dims(1, 2).matmul(kv);
            (weights, pooled)
        }
    };
    // The value projection per head.
    let wv = attn.value.weight.val().reshape([d, h, dk]).swap_dims(0, 1); // [H, D, dk]
    let mut ctx = pooled.swap_dims(0, 1).matmul(wv).swap_dims(0, 1); // [S, H, dk]
    if let Some(bv) = &attn.value.bias {
        // The weights sum to 1 without dropout; with it, their sum scales the bias as there.
        let wsum = weights.clone().sum_dim(1).reshape([s, h, 1]);
        ctx = ctx + wsum * bv.val().reshape([1, h, dk]);
    }
    (dense(&attn.output, ctx.reshape([s, 1, d])), weights)
}
