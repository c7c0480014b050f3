//! The LSTM recurrence as one operation: the gate activations, the cell and hidden states of
//! every step in one pass over the rows per step, and backpropagation through time in one
//! backward step, as PyTorch's fused LSTM does.
use super::{FlexInput, contiguous, flex_input, flex_tensor, give_grad, take_grad, values};
use burn::prelude::*;
use burn_autodiff::checkpoint::base::Checkpointer;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, Ops};
use burn_flex::{Flex, FlexTensor};
use rayon::prelude::*;
use std::sync::Arc;

/// `h_t, c_t` of every step of an LSTM with zero initial state: `zx` [T, R, 4H] holds each
/// step's input projection plus biases, step-major (gates in the order input, forget, output,
/// then the cell candidate), `wh` [H, 4H] the recurrent weights; `z_t = zx_t + h_{t-1} wh`,
/// sigmoid gates, tanh candidate and cell activation. Returns the hidden states [R, T, H], or
/// `None` off Flex (the caller then composes the same maths from Burn's operations).
///
/// Step-major because each step reads and writes every row's gates and cell: in row-major
/// [R, T, *] buffers the rows of one step lie 16 KiB apart, each on its own page.
pub fn recurrence(zx: &Tensor<3>, wh: &Tensor<2>) -> Option<Tensor<3>> {
    let [t, r, g] = zx.dims();
    let h = wh.dims()[0];
    if g != 4 * h || wh.dims()[1] != g || r == 0 || t == 0 || h == 0 {
        return None;
    }
    match (flex_input(zx)?, flex_input(wh)?) {
        (FlexInput::Plain(zx), FlexInput::Plain(wh)) => {
            let fwd = forward(&contiguous(&zx), &contiguous(&wh), [r, t, h]);
            Some(super::from_plain(flex_tensor(fwd.hidden, &[r, t, h])))
        }
        (FlexInput::Tracked(zx_ad), FlexInput::Tracked(wh_ad)) => {
            let wh = contiguous(wh_ad.primitive());
            let fwd = forward(&contiguous(zx_ad.primitive()), &wh, [r, t, h]);
            let out = flex_tensor(fwd.hidden, &[r, t, h]);
            let state = LstmState {
                dims: [r, t, h],
                gates: Arc::new(fwd.gates),
                cells: Arc::new(fwd.cells),
                // The output shares its buffer: the hidden states are the products' operands.
                hidden: out.clone(),
                wh,
            };
            Some(super::record(
                LstmBackward,
                [zx_ad.node(), wh_ad.node()],
                state,
                out,
            ))
        }
        _ => None,
    }
}

/// What the forward pass computes and keeps.
struct Forward {
    /// Hidden states [R, T, H].
    hidden: Vec<f32>,
    /// Activated gates [T, R, 4H]: sigmoid(i, f, o), tanh(g).
    gates: Vec<f32>,
    /// Cell states [T, R, H].
    cells: Vec<f32>,
}

fn forward(zx: &FlexTensor, wh: &FlexTensor, [r, t, h]: [usize; 3]) -> Forward {
    let g = 4 * h;
    let (zx, wh) = (values(zx), values(wh));
    // Gates and cells step-major ([T, R, *]); the hidden states in the output's [R, T, H].
    let mut gates = super::zeros(t * r * g);
    let mut cells = super::zeros(t * r * h);
    let mut hidden = super::zeros(r * t * h);
    // The previous step's hidden states (a copy, as the rows' chunks of `hidden` are written
    // in parallel) and their recurrent product `h_{t-1} wh`, reused across the steps.
    let mut h_prev = vec![0.0_f32; r * h];
    let mut rec_buf = vec![0.0_f32; r * g];
    for s in 0..t {
        if s > 0 {
            super::dense::product(
                [r, g, h],
                &mut rec_buf,
                false,
                (&h_prev, 1, h as isize),
                (wh, 1, g as isize),
                super::dense::parallelism(r, g, h),
            );
        }
        let rec = (s > 0).then_some(rec_buf.as_slice());
        let z_step = &zx[s * r * g..][..r * g];
        let (cells_before, cells_now) = cells.split_at_mut(s * r * h);
        let c_prev = (s > 0).then(|| &cells_before[(s - 1) * r * h..]);
        gates[s * r * g..(s + 1) * r * g]
            .par_chunks_mut(g)
            .zip(cells_now[..r * h].par_chunks_mut(h))
            .zip(hidden.par_chunks_mut(t * h))
            .zip(h_prev.par_chunks_mut(h))
            .enumerate()
            .with_min_len(32)
            .for_each(|(row, (((act, c), hidden), h_out))| {
                super::simd(|| {
                    let z = &z_step[row * g..][..g];
                    match rec {
                        Some(rec) => {
                            let rec = &rec[row * g..][..g];
                            for k in 0..g {
                                act[k] = z[k] + rec[k];
                            }
                        }
                        None => act.copy_from_slice(z),
                    }
                    let (sig, cand) = act.split_at_mut(3 * h);
                    sig.iter_mut().for_each(|x| *x = super::sigmoid(*x));
                    cand.iter_mut().for_each(|x| *x = super::tanh(*x));
                    let c_prev = c_prev.map(|cp| &cp[row * h..][..h]);
                    let hs = &mut hidden[s * h..][..h];
                    for k in 0..h {
                        let (i, f, o, gc) = (sig[k], sig[h + k], sig[2 * h + k], cand[k]);
                        let cp = c_prev.map_or(0.0, |cp| cp[k]);
                        c[k] = f * cp + i * gc;
                        let hk = o * super::tanh(c[k]);
                        hs[k] = hk;
                        h_out[k] = hk;
                    }
                })
            });
    }
    Forward {
        hidden,
        gates,
        cells,
    }
}

/// What backpropagation through time needs.
#[derive(Clone, Debug)]
struct LstmState {
    dims: [usize; 3],
    gates: Arc<Vec<f32>>,
    cells: Arc<Vec<f32>>,
    /// The hidden states [R, T, H] (the forward pass's output).
    hidden: FlexTensor,
    /// [H, 4H], contiguous.
    wh: FlexTensor,
}

#[derive(Debug)]
struct LstmBackward;

impl Backward<Flex, 2> for LstmBackward {
    type State = LstmState;

    fn backward(self, ops: Ops<LstmState, 2>, grads: &mut Gradients, _: &mut Checkpointer) {
        let LstmState {
            dims: [r, t, h],
            gates,
            cells,
            hidden,
            wh,
        } = ops.state.clone();
        let g = 4 * h;
        let d_hidden = take_grad(grads, &ops);
        let d_hidden = values(&d_hidden);
        let (hidden, wh) = (values(&hidden), values(&wh));
        // Step-major like `zx`: each step's slice is that step's gate gradients dz.
        let mut d_zx = super::zeros(t * r * g);
        let mut d_cell = vec![0.0_f32; r * h];
        // The hidden-state gradient carried back through `wh`, reused across the steps; the
        // weight gradient accumulates in place.
        let mut d_h_rec = vec![0.0_f32; r * h];
        let mut d_wh = vec![0.0_f32; h * g];
        for s in (0..t).rev() {
            let rec = (s + 1 < t).then_some(d_h_rec.as_slice());
            let (act_step, c_step) = (&gates[s * r * g..][..r * g], &cells[s * r * h..][..r * h]);
            let c_prev = (s > 0).then(|| &cells[(s - 1) * r * h..][..r * h]);
            let d_z = &mut d_zx[s * r * g..][..r * g];
            d_z.par_chunks_mut(g)
                .zip(d_cell.par_chunks_mut(h))
                .enumerate()
                .with_min_len(32)
                .for_each(|(row, (dz, dc_next))| {
                    super::simd(|| {
                        let act = &act_step[row * g..][..g];
                        let c = &c_step[row * h..][..h];
                        let c_prev = c_prev.map(|cp| &cp[row * h..][..h]);
                        let dh_out = &d_hidden[(row * t + s) * h..][..h];
                        for k in 0..h {
                            let (i, f, o, gc) =
                                (act[k], act[h + k], act[2 * h + k], act[3 * h + k]);
                            let dh = dh_out[k] + rec.map_or(0.0, |rec| rec[row * h + k]);
                            let tc = super::tanh(c[k]);
                            let dc = dh * o * (1.0 - tc * tc) + dc_next[k];
                            let cp = c_prev.map_or(0.0, |cp| cp[k]);
                            dz[k] = dc * gc * i * (1.0 - i);
                            dz[h + k] = dc * cp * f * (1.0 - f);
                            dz[2 * h + k] = dh * tc * o * (1.0 - o);
                            dz[3 * h + k] = dc * i * (1.0 - gc * gc);
                            dc_next[k] = dc * f;
                        }
                    })
                });
            if s > 0 {
                let d_z = &d_zx[s * r * g..][..r * g];
                // d h_{t-1} = dz whᵀ (wh read with its strides swapped).
                super::dense::product(
                    [r, h, g],
                    &mut d_h_rec,
                    false,
                    (d_z, 1, g as isize),
                    (wh, g as isize, 1),
                    super::dense::parallelism(r, h, g),
                );
                // d wh += h_{t-1}ᵀ dz: step s - 1 of every row of `hidden` (row stride T H).
                super::dense::product(
                    [h, g, r],
                    &mut d_wh,
                    true,
                    (&hidden[(s - 1) * h..], (t * h) as isize, 1),
                    (d_z, 1, g as isize),
                    super::dense::parallelism(h, g, r),
                );
            }
        }
        give_grad(grads, &ops, 0, flex_tensor(d_zx, &[t, r, g]));
        give_grad(grads, &ops, 1, flex_tensor(d_wh, &[h, g]));
    }
}
