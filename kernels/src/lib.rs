//! Fused CPU kernels for the model's hottest parts on Burn's Flex backend, each a custom
//! autodiff operation with a hand-written backward pass: the dense layers ([`dense`]), the
//! residual LayerNorms ([`norm`]), the LSTM recurrence ([`lstm`]), the multi-head attention
//! core ([`attention`]), the profiler's single-query horizon attention ([`single_query`]), the
//! endpoint risks of the intentions ([`risk`]), GELU ([`activation`]) and `narrow`'s backward
//! pass ([`slice`]).
//!
//! Why: composed from Burn's tensor operations, each of these is dozens of small operations
//! (per step, per head, per field term), each allocating its output and recording a graph node,
//! and Flex evaluates `exp`, `tanh`, the sigmoid and `erf` one element at a time on one thread.
//! Here each is one operation that keeps what its backward pass needs, with the element-wise
//! work across rayon's threads, through vectorisable approximations ([`exp`], [`sigmoid`],
//! [`tanh`], [`ln`]) and 8-lane helpers (`axpy`, `dot`, `sum`, `max`, `map8`, `zip_map8`) in
//! loops compiled for AVX2 where the CPU has it (`simd`, `simd_kernel!`); the matrix products
//! are `gemm` calls on strided operands, into buffers of our own, built block by block while
//! in cache (`par_row_blocks`).
//!
//! Every fused operation has a composed twin built from Burn's operations, which every other
//! backend (NdArray, LibTorch, the GPU backends) runs and the tests compare against, values and
//! gradients.
//!
//! **One switch, one fallback contract.** Every fused operation asks [`flex_input`] for its
//! operands' Flex primitives and, where it gets `None`, returns `None` (or takes its composed
//! twin itself): the caller then runs the composed twin. `flex_input` answers `None` on any
//! backend but Flex, under [`Kernels::Burn`] ([`set_kernels`]: `rhp-train --kernels burn`,
//! `rhp-eval --kernels burn`), and always when the crate is built without its default
//! `fused` feature. `train/tests/kernels_parity.rs` checks that the whole model's loss and
//! gradients agree on both paths.
use burn::prelude::*;
use burn::tensor::TensorData;
use burn_autodiff::Autodiff;
use burn_autodiff::checkpoint::strategy::NoCheckpointing;
use burn_autodiff::grads::Gradients;
use burn_autodiff::ops::{Backward, NodeGuard, Ops, OpsKind};
use burn_flex::{Flex, FlexTensor};

/// Flex's autodiff float primitive.
pub(crate) type AutodiffTensor = burn_backend::tensor::FloatTensor<Autodiff<Flex>>;

pub mod activation;
pub mod attention;
pub mod dense;
pub mod field;
pub mod lstm;
pub mod norm;
pub mod risk;
pub mod single_query;
pub mod slice;

/// A float tensor as Flex sees it: tracked by autodiff, or plain (inference).
pub(crate) enum FlexInput {
    /// On `Device::flex().autodiff()`.
    Tracked(AutodiffTensor),
    /// On `Device::flex()`.
    Plain(FlexTensor),
}

/// Which implementation the model's hot operations take on Flex.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Kernels {
    /// This module's fused kernels (where the crate's `fused` feature is on).
    #[default]
    Fused,
    /// The composed twins built from Burn's operations, as every other backend runs them.
    Burn,
}

impl Kernels {
    /// The names, as `--kernels` takes them.
    pub const NAMES: [&str; 2] = ["fused", "burn"];
}

impl std::str::FromStr for Kernels {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "fused" => Ok(Kernels::Fused),
            "burn" => Ok(Kernels::Burn),
            other => Err(format!("unknown kernels `{other}` (fused or burn)")),
        }
    }
}

/// The process-wide choice (0: fused, 1: Burn's operations).
static KERNELS: std::sync::atomic::AtomicU8 = std::sync::atomic::AtomicU8::new(0);

/// Sets which implementation the model's operations take from now on, in every thread.
pub fn set_kernels(kernels: Kernels) {
    let v = match kernels {
        Kernels::Fused => 0,
        Kernels::Burn => 1,
    };
    KERNELS.store(v, std::sync::atomic::Ordering::Relaxed);
}

/// The implementation the model's operations take: [`Kernels::Burn`] where set so, or where
/// the crate is built without its `fused` feature.
pub fn kernels() -> Kernels {
    if cfg!(feature = "fused") && KERNELS.load(std::sync::atomic::Ordering::Relaxed) == 0 {
        Kernels::Fused
    } else {
        Kernels::Burn
    }
}

/// The Flex primitive of `t`, or `None` on any other backend and under [`Kernels::Burn`]
/// (whose callers use the composed twin).
pub(crate) fn flex_input<const D: usize>(t: &Tensor<D>) -> Option<FlexInput> {
    if kernels() == Kernels::Burn {
        return None;
    }
    if let Ok(p) = t.clone().try_into_primitive::<Autodiff<Flex>>() {
        return Some(FlexInput::Tracked(p));
    }
    t.clone()
        .try_into_primitive::<Flex>()
        .ok()
        .map(FlexInput::Plain)
}

/// Whether the fused kernels run for `t` (Flex, under [`Kernels::Fused`]): callers that
/// prepare operands for a fused operation ask first.
pub fn on_fused_path<const D: usize>(t: &Tensor<D>) -> bool {
    flex_input(t).is_some()
}

/// Wraps an autodiff primitive back into a tensor.
pub(crate) fn from_tracked<const D: usize>(p: AutodiffTensor) -> Tensor<D> {
    Tensor::from_primitive::<Autodiff<Flex>>(p)
}

/// `out` as the output of the operation `op` on the tracked `inputs` (the guards that the
/// tracked primitives' `node()` gives): recorded with `state` for `op`'s backward pass where
/// some input needs a gradient, untracked otherwise.
pub(crate) fn record<const D: usize, const N: usize, O: Backward<Flex, N>>(
    op: O,
    inputs: [NodeGuard; N],
    state: O::State,
    out: FlexTensor,
) -> Tensor<D> {
    let out = match op
        .prepare::<NoCheckpointing>(inputs)
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => prep.finish(state, out),
        OpsKind::UnTracked(prep) => prep.finish(out),
    };
    from_tracked(out)
}

/// Wraps a plain Flex primitive back into a tensor.
pub(crate) fn from_plain<const D: usize>(p: FlexTensor) -> Tensor<D> {
    Tensor::from_primitive::<Flex>(p)
}

/// A contiguous f32 Flex tensor of `shape` holding `values`.
pub(crate) fn flex_tensor(values: Vec<f32>, shape: &[usize]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape.to_vec()))
}

/// The values of `t` in row-major order (copied only where `t` is not contiguous f32).
pub(crate) fn contiguous(t: &FlexTensor) -> FlexTensor {
    if t.dtype() == burn::tensor::DType::F32 && t.as_slice::<f32>().is_some() {
        t.clone()
    } else {
        t.to_contiguous()
    }
}

/// The row-major f32 values of a tensor returned by [`contiguous`].
pub(crate) fn values(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>()
        .expect("a contiguous f32 tensor (made by `contiguous`)")
}

/// Takes the gradient of an operation's output out of `grads`.
pub(crate) fn take_grad<S, const N: usize>(grads: &mut Gradients, ops: &Ops<S, N>) -> FlexTensor {
    contiguous(&grads.consume::<Flex>(&ops.node))
}

/// Adds `grad` to the gradient of the operation's input `k` where that input is tracked.
pub(crate) fn give_grad<S, const N: usize>(
    grads: &mut Gradients,
    ops: &Ops<S, N>,
    k: usize,
    grad: FlexTensor,
) {
    if let Some(parent) = &ops.parents[k] {
        grads.register::<Flex>(parent.id, grad);
    }
}

/// `e^x` within 2 ulp on [-87, 88] (clamped outside, so the result is finite and positive),
/// without branches or libm calls so that loops over it vectorise: `x = n ln 2 + r` with
/// `|r| <= ln 2 / 2`, a degree-7 polynomial for `e^r` (Cephes' `expf`), and `2^n` built in the
/// exponent bits.
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split in two so that n * LN2_HI is exact.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // 1.5 * 2^23: adding and subtracting it rounds to the nearest integer (SSE2 has no round).
    const ROUND: f32 = 12_582_912.0;
    // Plain comparisons (`clamp` and `max` carry NaN rules that cost extra vector operations);
    // a NaN stays NaN through the polynomial.
    let x = if x < -87.0 { -87.0 } else { x };
    let x = if x > 88.0 { 88.0 } else { x };
    let shifted = x * LOG2E + ROUND;
    let n = shifted - ROUND;
    // n as an integer from the low mantissa bits of `shifted` (exact: |n| < 2^22), which
    // avoids the saturating float-to-int conversion of `as`.
    let n_int = shifted.to_bits() as i32 - ROUND.to_bits() as i32;
    let r = x - n * LN2_HI - n * LN2_LO;
    let p = 1.987_569_1e-4_f32;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 0.166_666_65;
    let p = p * r + 0.5;
    let er = (p * r * r) + r + 1.0;
    er * f32::from_bits(((n_int + 127) << 23) as u32)
}

/// `e^x` through [`exp`], but exactly 0 below -87, where libm's `exp` gives 0 or a denormal
/// (and [`exp`] clamps): so a term far below every other weighs exactly nothing, as in the
/// composed paths.
#[inline(always)]
pub fn exp_or_zero(x: f32) -> f32 {
    let e = exp(x);
    if x < -87.0 { 0.0 } else { e }
}

/// `ln x` for a positive, finite, normal `x` within 2 ulp, without branches or libm calls
/// (Cephes' `logf`): `x = m 2^e` with `m` in `[sqrt 1/2, sqrt 2)`, a degree-9 polynomial in
/// `m - 1`, and `e ln 2` added in two parts.
#[inline(always)]
pub fn ln(x: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let mantissa = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000); // [1, 2)
    let high = mantissa > std::f32::consts::SQRT_2;
    let m = if high { 0.5 * mantissa } else { mantissa };
    let e = (exponent + high as i32) as f32;
    let f = m - 1.0;
    let z = f * f;
    let p = 7.037_683_6e-2_f32;
    let p = p * f - 1.151_461_1e-1;
    let p = p * f + 1.167_699_9e-1;
    let p = p * f - 1.242_014_1e-1;
    let p = p * f + 1.424_932_3e-1;
    let p = p * f - 1.666_805_8e-1;
    let p = p * f + 2.000_071_5e-1;
    let p = p * f - 2.499_999_4e-1;
    let p = p * f + 3.333_333e-1;
    let y = p * f * z + e * LN2_LO - 0.5 * z;
    f + y + e * LN2_HI
}

/// The logistic sigmoid `1 / (1 + e^-x)` through [`exp`].
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// `tanh x = 2 sigmoid(2x) - 1` through [`exp`]: within 1e-7 absolute (not relative: near 0
/// the subtraction leaves an f32 rounding of 1).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    2.0 / (1.0 + exp(-2.0 * x)) - 1.0
}

/// `y += a x` over the common length, 8 lanes at a time.
///
/// Why not a plain zip: over a run-time length LLVM vectorises with a wide unrolled main loop
/// (e.g. 32 elements) and a scalar remainder, so the model's short rows (16-wide heads, 9 to 31
/// keys) ran almost entirely in the scalar remainder. A fixed 8-wide inner loop is one AVX2
/// operation whatever the length.
#[inline(always)]
pub(crate) fn axpy(y: &mut [f32], a: f32, x: &[f32]) {
    let n = y.len().min(x.len());
    let (y8, y_rest) = y[..n].as_chunks_mut::<8>();
    let (x8, x_rest) = x[..n].as_chunks::<8>();
    for (yc, xc) in y8.iter_mut().zip(x8) {
        // Whole chunks loaded before the store: LLVM cannot always tell that `y` and `x` do
        // not overlap once this is inlined, and would keep interleaved scalar loads and stores.
        let (xv, mut yv) = (*xc, *yc);
        for l in 0..8 {
            yv[l] += a * xv[l];
        }
        *yc = yv;
    }
    for (y, x) in y_rest.iter_mut().zip(x_rest) {
        *y += a * x;
    }
}

/// `x = f(x)` element-wise by whole 8-lane chunks, the remainder (under 8 elements) through a
/// zero-padded chunk, so that a short row is whole vector operations whatever its length (see
/// [`axpy`]).
#[inline(always)]
pub(crate) fn map8(x: &mut [f32], f: impl Fn(f32) -> f32) {
    // Plain loops: `[f32; 8]::map` was left out of line, scalar.
    let lanes = |c: &mut [f32; 8]| {
        for v in c.iter_mut() {
            *v = f(*v);
        }
    };
    let (chunks, rest) = x.as_chunks_mut::<8>();
    chunks.iter_mut().for_each(lanes);
    if !rest.is_empty() {
        let (mut t, n) = ([0.0; 8], rest.len());
        t[..n].copy_from_slice(rest);
        lanes(&mut t);
        rest.copy_from_slice(&t[..n]);
    }
}

/// `y = f(y, x)` element-wise over the common length, by 8-lane chunks as [`map8`].
#[inline(always)]
pub(crate) fn zip_map8(y: &mut [f32], x: &[f32], f: impl Fn(f32, f32) -> f32) {
    let lanes = |yc: &mut [f32; 8], xc: &[f32; 8]| {
        let xc = *xc;
        for l in 0..8 {
            yc[l] = f(yc[l], xc[l]);
        }
    };
    let n = y.len().min(x.len());
    let (y8, y_rest) = y[..n].as_chunks_mut::<8>();
    let (x8, x_rest) = x[..n].as_chunks::<8>();
    y8.iter_mut().zip(x8).for_each(|(yc, xc)| lanes(yc, xc));
    if !y_rest.is_empty() {
        let (mut ty, mut tx, r) = ([0.0; 8], [0.0; 8], y_rest.len());
        ty[..r].copy_from_slice(y_rest);
        tx[..r].copy_from_slice(x_rest);
        lanes(&mut ty, &tx);
        y_rest.copy_from_slice(&ty[..r]);
    }
}

/// `Σ a b` over the common length in 8 interleaved partial sums (a single running sum is a
/// chain of dependent additions that the compiler may not reorder into vectors).
#[inline(always)]
pub(crate) fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let split = n / 8 * 8;
    let mut acc = [0.0_f32; 8];
    for (ac, bc) in a[..split].chunks_exact(8).zip(b[..split].chunks_exact(8)) {
        for l in 0..8 {
            acc[l] += ac[l] * bc[l];
        }
    }
    let tail: f32 = a[split..n]
        .iter()
        .zip(&b[split..n])
        .map(|(x, y)| x * y)
        .sum();
    acc.iter().sum::<f32>() + tail
}

/// `Σ x` in 8 interleaved partial sums (see [`dot`]).
#[inline(always)]
pub(crate) fn sum(x: &[f32]) -> f32 {
    let split = x.len() / 8 * 8;
    let mut acc = [0.0_f32; 8];
    for c in x[..split].chunks_exact(8) {
        for l in 0..8 {
            acc[l] += c[l];
        }
    }
    acc.iter().sum::<f32>() + x[split..].iter().sum::<f32>()
}

/// The largest element, NaNs ignored (`-inf` for an empty slice or all NaN), in 8 lanes (see
/// [`dot`]).
#[inline(always)]
pub(crate) fn max(x: &[f32]) -> f32 {
    // A plain comparison: `f32::max` has the same result here (the running maximum is never
    // NaN) but its NaN rule costs extra vector operations.
    let larger = |m: f32, v: f32| if v > m { v } else { m };
    let split = x.len() / 8 * 8;
    let mut acc = [f32::NEG_INFINITY; 8];
    for c in x[..split].chunks_exact(8) {
        for l in 0..8 {
            acc[l] = larger(acc[l], c[l]);
        }
    }
    x[split..]
        .iter()
        .chain(&acc)
        .fold(f32::NEG_INFINITY, |m, &v| larger(m, v))
}

/// A new `rows` x `width` row-major matrix built by blocks of `block` rows on rayon's threads:
/// each block's rows are set to `init_row` (zeros where `None`) and the block is then handed to
/// `fill(first_row, block_values)` in the same task.
///
/// Why not `vec![0.0; n]` (or a bias pre-fill) and then a parallel pass: that is a separate
/// single-threaded pass over memory that has gone cold by the time the kernel reads it. Here
/// each block is written just before the kernel uses it, while it is in cache.
pub(crate) fn par_row_blocks(
    rows: usize,
    width: usize,
    block: usize,
    init_row: Option<&[f32]>,
    fill: impl Fn(usize, &mut [f32]) + Sync,
) -> Vec<f32> {
    use rayon::prelude::*;
    use std::mem::MaybeUninit;
    let (len, block) = (rows * width, block.max(1));
    if let Some(row) = init_row {
        assert_eq!(row.len(), width, "the initial row has the matrix's width");
    }
    let mut out: Vec<f32> = Vec::with_capacity(len);
    if len == 0 {
        return out;
    }
    out.spare_capacity_mut()[..len]
        .par_chunks_mut(block * width)
        .enumerate()
        .for_each(|(i, values)| {
            match init_row {
                Some(row) => values.chunks_exact_mut(width).for_each(|v| {
                    v.iter_mut().zip(row).for_each(|(v, x)| {
                        v.write(*x);
                    })
                }),
                None => values.fill(MaybeUninit::new(0.0)),
            }
            // SAFETY: every element of `values` was written just above (`init_row` has
            // `width` values, asserted above), and `MaybeUninit<f32>` has the layout of `f32`.
            let values = unsafe {
                std::slice::from_raw_parts_mut(values.as_mut_ptr().cast::<f32>(), values.len())
            };
            fill(i * block, values);
        });
    // SAFETY: the chunks cover `..len` of the capacity, and each was initialised above.
    unsafe { out.set_len(len) };
    out
}

/// Buffers from this many values up are zeroed across rayon's threads by [`zeros`].
const PAR_ZEROS_MIN: usize = 1 << 15;

/// A zeroed buffer of `len` values for a kernel to fill, zeroed in blocks across rayon's
/// threads where it is large: `vec![0.0; len]` zeroes recycled memory on the calling thread
/// alone, a serial pass (up to 30 MB: the decoder's attention weights) between two parallel
/// loops.
pub(crate) fn zeros(len: usize) -> Vec<f32> {
    if len < PAR_ZEROS_MIN {
        return vec![0.0; len];
    }
    par_row_blocks(len, 1, PAR_ZEROS_MIN / 2, None, |_, _| {})
}

/// Two sums over `rows` rows (a weight's and a bias's gradient, say) as partial sums over
/// blocks of `block` rows, each `partial(first_row, end_row)` on rayon's threads, added in
/// block order: the result does not depend on the thread count.
pub(crate) fn sum_row_blocks(
    rows: usize,
    block: usize,
    partial: impl Fn(usize, usize) -> (Vec<f32>, Vec<f32>) + Sync,
) -> (Vec<f32>, Vec<f32>) {
    use rayon::prelude::*;
    let blocks = rows.div_ceil(block).max(1);
    let partials: Vec<(Vec<f32>, Vec<f32>)> = (0..blocks)
        .into_par_iter()
        .map(|i| {
            let r0 = (i * block).min(rows);
            partial(r0, (r0 + block).min(rows))
        })
        .collect();
    let mut parts = partials.into_iter();
    let first = parts.next().unwrap_or_default();
    parts.fold(first, |(mut a, mut b), (pa, pb)| {
        a.iter_mut().zip(&pa).for_each(|(s, x)| *s += x);
        b.iter_mut().zip(&pb).for_each(|(s, x)| *s += x);
        (a, b)
    })
}

/// Whether the CPU has AVX2 and FMA, the features [`simd`] and `simd_kernel!` compile their
/// fast copies for (detected once, then cached by the standard library).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn has_avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// Defines `fn $name(args) -> R` that runs `$kernel(args)` (an `#[inline(always)]` function)
/// compiled for AVX2 and FMA where the CPU has them, else as built: the same as [`simd`] for a
/// kernel too large for LLVM to inline into `simd`'s AVX2 copy of a closure (it then stays a
/// separate function compiled for SSE2, its loops scalar).
macro_rules! simd_kernel {
    ($name:ident($($arg:ident: $ty:ty),* $(,)?) => $kernel:path) => {
        $crate::simd_kernel!($name($($arg: $ty),*) -> () => $kernel);
    };
    ($name:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty => $kernel:path) => {
        #[allow(clippy::too_many_arguments)]
        fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn avx2($($arg: $ty),*) -> $ret {
                    $kernel($($arg),*)
                }
                if $crate::has_avx2_fma() {
                    // SAFETY: the CPU has the features `avx2` is compiled for (checked above).
                    return unsafe { avx2($($arg),*) };
                }
            }
            $kernel($($arg),*)
        }
    };
}
pub(crate) use simd_kernel;

/// Runs `f` compiled for AVX2 and FMA where the CPU has them, else as built (SSE2 on x86-64):
/// the kernels' loops then vectorise 8 lanes wide with fused multiply-adds. The kernels are
/// `#[inline(always)]` so that they are compiled into the AVX2 copy of `f`.
#[inline(always)]
pub(crate) fn simd<R>(f: impl FnOnce() -> R) -> R {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx2,fma")]
        fn avx2<R>(f: impl FnOnce() -> R) -> R {
            f()
        }
        if has_avx2_fma() {
            // SAFETY: the CPU has the features `avx2` is compiled for (checked just above).
            return unsafe { avx2(f) };
        }
    }
    f()
}

/// Runs `op` on a worker thread of rayon's global pool (in place where the caller is one), so
/// that the parallel loops inside it (the fused kernels', `gemm`'s, Flex's) are shared with the
/// calling thread.
///
/// Why: a parallel loop started from a thread outside the pool is injected into the pool while
/// that thread sleeps until the loop ends, and every serial operation between two loops then
/// runs on it while the pool's workers fall asleep: one sleep and two wake-ups per loop, hundreds
/// per training step, and a core idle meanwhile. On a worker, the caller takes its share of each
/// loop and the serial operations run on a pool thread. Measured on the 2-core machine (Flex, 2
/// threads, N = 8), side by side: training 269 -> 294 windows/s, with bit-identical results.
pub fn in_pool<R: Send>(op: impl FnOnce() -> R + Send) -> R {
    // `rayon::scope` runs its closure in the pool (documented), with nothing spawned into it.
    rayon::scope(|_| op())
}

/// [`in_pool`] where `t` is on Flex, whose kernels and products run on rayon's pool; `op` on the
/// calling thread on every other backend, which bring threads of their own (LibTorch's step and
/// its batch-1 inference ran up to 2x slower when called from a pool thread).
pub fn in_pool_on_flex<const D: usize, R: Send>(t: &Tensor<D>, op: impl FnOnce() -> R + Send) -> R {
    if flex_input(t).is_some() {
        in_pool(op)
    } else {
        op()
    }
}

/// Helpers shared by the kernels' tests and the networks' tests of them (rhp-model).
#[doc(hidden)]
pub mod test_support {
    use burn::prelude::*;

    /// The f32 values of a tensor, row-major.
    #[cfg_attr(not(feature = "fused"), allow(dead_code))]
    pub fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().expect("f32 tensor data")
    }

    /// The largest absolute difference of two tensors of one shape.
    pub fn max_diff<const D: usize>(a: Tensor<D>, b: Tensor<D>) -> f32 {
        (a - b).abs().max().into_scalar()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lane_helpers_match_plain_loops() {
        for n in [0, 1, 7, 8, 9, 16, 31, 33, 64] {
            let a: Vec<f32> = (0..n).map(|i| ((i * 37) % 11) as f32 - 5.0).collect();
            let b: Vec<f32> = (0..n).map(|i| ((i * 13) % 7) as f32 * 0.5).collect();
            let want_dot: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
            // Small integers and halves: every order of summation is exact.
            assert_eq!(dot(&a, &b), want_dot, "dot {n}");
            assert_eq!(sum(&a), a.iter().sum::<f32>(), "sum {n}");
            let want_max = a.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
            assert_eq!(max(&a), want_max, "max {n}");
            let mut with_nan = a.clone();
            with_nan.iter_mut().step_by(3).for_each(|v| *v = f32::NAN);
            let want_max = with_nan.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
            assert_eq!(max(&with_nan), want_max, "max with NaN {n}");
            let mut y = b.clone();
            axpy(&mut y, 2.0, &a);
            let want: Vec<f32> = b.iter().zip(&a).map(|(y, x)| y + 2.0 * x).collect();
            assert_eq!(y, want, "axpy {n}");
            let mut y = b.clone();
            map8(&mut y, |v| 3.0 * v - 1.0);
            let want: Vec<f32> = b.iter().map(|v| 3.0 * v - 1.0).collect();
            assert_eq!(y, want, "map8 {n}");
            let mut y = b.clone();
            zip_map8(&mut y, &a, |y, x| y * x + 1.0);
            let want: Vec<f32> = b.iter().zip(&a).map(|(y, x)| y * x + 1.0).collect();
            assert_eq!(y, want, "zip_map8 {n}");
        }
    }

    #[test]
    fn the_approximations_match_libm() {
        let mut worst = [0.0_f64; 3];
        for k in -20_000..=20_000 {
            let x = k as f32 * 4e-3; // [-80, 80]
            let e = exp(x) as f64;
            let want = (x as f64).exp();
            worst[0] = worst[0].max(((e - want) / want).abs());
            let s = sigmoid(x / 8.0) as f64;
            let want = 1.0 / (1.0 + (-(x as f64) / 8.0).exp());
            worst[1] = worst[1].max((s - want).abs());
            let t = tanh(x / 8.0) as f64;
            worst[2] = worst[2].max((t - (x as f64 / 8.0).tanh()).abs());
        }
        assert!(worst[0] < 3e-7, "exp relative error {}", worst[0]);
        // ln over 1e-30 .. 1e30, relative to max(1, |ln x|) (absolute near x = 1).
        let mut worst_ln = 0.0_f64;
        for k in -30_000..=30_000 {
            let x = 10f64.powf(k as f64 * 1e-3) as f32;
            let want = (x as f64).ln();
            let err = (ln(x) as f64 - want).abs() / want.abs().max(1.0);
            worst_ln = worst_ln.max(err);
        }
        assert!(worst_ln < 3e-7, "ln error {worst_ln}");
        assert_eq!(ln(1.0), 0.0);
        assert_eq!(exp_or_zero(-87.5), 0.0);
        assert!(exp_or_zero(-86.5) > 0.0);
        assert!(worst[1] < 2e-7, "sigmoid absolute error {}", worst[1]);
        assert!(worst[2] < 3e-7, "tanh absolute error {}", worst[2]);
        // Clamped, not overflowing or vanishing to 0.
        assert!(exp(1e4).is_finite() && exp(-1e4) > 0.0);
        assert!((0.0..1e-37).contains(&sigmoid(-1e4)));
        assert_eq!(tanh(1e4), 1.0);
        assert_eq!(tanh(-1e4), -1.0);
    }
}
