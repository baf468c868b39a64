//! Fused operations with hand-written backward passes for burn's `flex` CPU backend.
//!
//! At the `tiny` size the autodiff graph's per-node cost (an allocation, a kernel launch and a
//! backward step per node, plus recomputing `exp` in backward) dominates the train step, so
//! the elementwise chains of the model run here as one graph node each: the forward works on
//! contiguous `f32` buffers, saves what its backward needs, and the backward is written out by
//! hand (no recomputation). Every entry point returns `None` when its inputs do not live on
//! `flex` (plain or `Autodiff<Flex>` without checkpointing) in `f32`; callers then run the plain
//! burn ops, which compute the same function (tests check values and gradients against them).

use std::fmt::Debug;
use std::marker::PhantomData;
use std::sync::Arc;

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::{Flex, FlexTensor, Layout};
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::prelude::*;
use burn::tensor::{DType, Shape, TensorData};
use rayon::prelude::*;

type Ad = Autodiff<Flex>;

/// A fused operation over `N` float inputs with one float output, on `flex` tensors.
trait TensorKernel<const N: usize>: Clone + Send + Sync + Debug + 'static {
    /// What the forward keeps for the backward besides the inputs (cheap to clone).
    type Saved: Clone + Send + Debug + 'static;

    /// The output, and (when `track`) the saved state. Inputs are contiguous.
    fn forward(&self, x: [&FlexTensor; N], track: bool) -> (FlexTensor, Option<Self::Saved>);

    /// Gradients of the inputs whose `need` flag is set, from the output gradient `g`.
    fn backward(
        &self,
        saved: &Self::Saved,
        x: [&FlexTensor; N],
        g: FlexTensor,
        need: [bool; N],
    ) -> [Option<FlexTensor>; N];
}

/// A fused kernel written on contiguous `f32` buffers (adapted by [`Slices`]).
trait Kernel<const N: usize>: Clone + Send + Sync + Debug + 'static {
    /// What the forward keeps for the backward (cheap to clone: `Arc`s).
    type Saved: Clone + Send + Debug + 'static;

    /// Output data and shape, and (when `track`) the saved state. Inputs are contiguous.
    fn forward(
        &self,
        x: [&[f32]; N],
        shapes: [&[usize]; N],
        track: bool,
    ) -> (Vec<f32>, Vec<usize>, Option<Self::Saved>);

    /// Gradients of the inputs whose `need` flag is set, from the output gradient `g`.
    fn backward(&self, saved: &Self::Saved, x: [&[f32]; N], g: &[f32], need: [bool; N]) -> [Option<Vec<f32>>; N];
}

/// A [`Kernel`] as a [`TensorKernel`].
#[derive(Clone, Debug)]
struct Slices<K>(K);

impl<K: Kernel<N>, const N: usize> TensorKernel<N> for Slices<K> {
    type Saved = K::Saved;

    fn forward(&self, x: [&FlexTensor; N], track: bool) -> (FlexTensor, Option<Self::Saved>) {
        let shapes: [Vec<usize>; N] = x.map(|t| t.layout().shape().to_vec());
        let (data, shape, saved) = self.0.forward(x.map(f32s), shapes.each_ref().map(|s| s.as_slice()), track);
        (flex(data, Shape::from(shape)), saved)
    }

    fn backward(
        &self,
        saved: &Self::Saved,
        x: [&FlexTensor; N],
        g: FlexTensor,
        need: [bool; N],
    ) -> [Option<FlexTensor>; N] {
        let g = contiguous(g);
        let gs = self.0.backward(saved, x.map(f32s), f32s(&g), need);
        let mut out = gs.into_iter().zip(x).map(|(g, t)| g.map(|g| flex(g, t.layout().shape().clone())));
        std::array::from_fn(|_| out.next().flatten())
    }
}

/// Everything a fused node's backward step needs.
#[derive(Clone, Debug)]
struct State<K: TensorKernel<N>, const N: usize> {
    kernel: K,
    saved: K::Saved,
    inputs: [FlexTensor; N],
}

#[derive(Debug)]
struct Step<K>(PhantomData<K>);

impl<K: TensorKernel<N>, const N: usize> Backward<Flex, N> for Step<K> {
    type State = State<K, N>;

    fn backward(self, ops: Ops<Self::State, N>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let grad = grads.consume::<Flex>(&ops.node);
        let need = ops.parents.each_ref().map(|p| p.is_some());
        let st = &ops.state;
        let gs = st.kernel.backward(&st.saved, st.inputs.each_ref(), grad, need);
        for (parent, g) in ops.parents.iter().zip(gs) {
            if let (Some(parent), Some(g)) = (parent, g) {
                grads.register::<Flex>(parent.id, g);
            }
        }
    }
}

fn contiguous(t: FlexTensor) -> FlexTensor {
    if t.as_slice::<f32>().is_some() { t } else { t.to_contiguous() }
}

fn f32s(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>().unwrap_or(&[])
}

fn flex(data: Vec<f32>, shape: Shape) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(data, shape))
}

/// A float tensor of any rank, as a kernel input.
trait Input {
    fn f32_on(&self) -> Option<bool>;
    fn ad(&self) -> Option<FloatTensor<Ad>>;
    fn plain(&self) -> Option<FlexTensor>;
}

impl<const D: usize> Input for Tensor<D> {
    /// `Some(autodiff?)` for an `f32` tensor.
    fn f32_on(&self) -> Option<bool> {
        (self.dtype() == DType::F32).then(|| self.device().is_autodiff())
    }

    fn ad(&self) -> Option<FloatTensor<Ad>> {
        self.clone().try_into_primitive::<Ad>().ok()
    }

    fn plain(&self) -> Option<FlexTensor> {
        self.clone().try_into_primitive::<Flex>().ok()
    }
}

/// Runs `kernel` on `inputs` if they are all `flex` `f32` tensors (all autodiff or all not).
fn run<K: TensorKernel<N>, const N: usize, const D: usize>(kernel: K, inputs: [&dyn Input; N]) -> Option<Tensor<D>> {
    let kinds: Vec<bool> = inputs.iter().map(|t| t.f32_on()).collect::<Option<_>>()?;
    let autodiff = *kinds.first()?;
    if kinds.iter().any(|&k| k != autodiff) {
        return None;
    }
    if autodiff {
        let ads: Vec<FloatTensor<Ad>> = inputs.iter().map(|t| t.ad()).collect::<Option<_>>()?;
        let ads: [FloatTensor<Ad>; N] = ads.try_into().ok()?;
        let nodes = ads.each_ref().map(|t| t.node());
        let prims = ads.map(|t| contiguous(t.into_primitive()));
        let out = match Step::<K>(PhantomData).prepare::<NoCheckpointing>(nodes).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let (out, saved) = kernel.forward(prims.each_ref(), true);
                prep.finish(State { kernel, saved: saved?, inputs: prims }, out)
            }
            OpsKind::UnTracked(prep) => prep.finish(kernel.forward(prims.each_ref(), false).0),
        };
        Some(Tensor::from_primitive::<Ad>(out))
    } else {
        let prims: Vec<FlexTensor> = inputs.iter().map(|t| t.plain().map(contiguous)).collect::<Option<_>>()?;
        let prims: [FlexTensor; N] = prims.try_into().ok()?;
        Some(Tensor::from_primitive::<Flex>(kernel.forward(prims.each_ref(), false).0))
    }
}

/// `σ(x)`, the way `flex` evaluates it (no overflow for large `|x|`).
fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

/// `2·√(2/π)`: `gelu_tanh(x) = x·σ(C·x·(1 + 0.044715·x²))`.
const GELU_C: f32 = (2.0 * core::f64::consts::FRAC_2_SQRT_PI * core::f64::consts::FRAC_1_SQRT_2) as f32;
const GELU_C3: f32 = (2.0 * core::f64::consts::FRAC_2_SQRT_PI * core::f64::consts::FRAC_1_SQRT_2 * 0.044715) as f32;

/// `σ(u(x))` of the tanh-GELU and `du/dx`.
fn gelu_parts(x: f32) -> f32 {
    let inner = x * x * GELU_C3 + GELU_C;
    sigmoid(x * inner)
}

/// `d gelu / dx` from `x` and `s = σ(u(x))`.
fn gelu_grad(x: f32, s: f32) -> f32 {
    s + x * s * (1.0 - s) * (GELU_C + 3.0 * GELU_C3 * x * x)
}

/// `x ↦ x·σ(…)` (see [`crate::layers::gelu_tanh`]); saves the sigmoid.
#[derive(Clone, Debug)]
struct Gelu;

impl Kernel<1> for Gelu {
    type Saved = Arc<Vec<f32>>;

    fn forward(
        &self,
        [x]: [&[f32]; 1],
        [shape]: [&[usize]; 1],
        track: bool,
    ) -> (Vec<f32>, Vec<usize>, Option<Self::Saved>) {
        let s: Vec<f32> = x.iter().map(|&v| gelu_parts(v)).collect();
        let y = x.iter().zip(&s).map(|(&v, &s)| v * s).collect();
        (y, shape.to_vec(), track.then(|| Arc::new(s)))
    }

    fn backward(&self, s: &Self::Saved, [x]: [&[f32]; 1], g: &[f32], _need: [bool; 1]) -> [Option<Vec<f32>>; 1] {
        [Some(x.iter().zip(s.iter()).zip(g).map(|((&x, &s), &g)| g * gelu_grad(x, s)).collect())]
    }
}

/// GeGLU on a fused `[gate, up]` last axis: `gelu_tanh(gate)·up`, half the width out.
/// Saves the sigmoids and the half width.
#[derive(Clone, Debug)]
struct GeGlu;

impl Kernel<1> for GeGlu {
    type Saved = (Arc<Vec<f32>>, usize);

    fn forward(
        &self,
        [x]: [&[f32]; 1],
        [shape]: [&[usize]; 1],
        track: bool,
    ) -> (Vec<f32>, Vec<usize>, Option<Self::Saved>) {
        let w = shape.last().copied().unwrap_or(0).max(1);
        let i = w / 2;
        let mut s = Vec::with_capacity(x.len() / 2);
        let mut y = Vec::with_capacity(x.len() / 2);
        for row in x.chunks_exact(w) {
            let (gate, up) = row.split_at(i);
            for (&a, &u) in gate.iter().zip(up) {
                let sv = gelu_parts(a);
                s.push(sv);
                y.push(a * sv * u);
            }
        }
        let mut out = shape.to_vec();
        if let Some(l) = out.last_mut() {
            *l = i;
        }
        (y, out, track.then(|| (Arc::new(s), i)))
    }

    fn backward(&self, (s, i): &Self::Saved, [x]: [&[f32]; 1], g: &[f32], _need: [bool; 1]) -> [Option<Vec<f32>>; 1] {
        let i = (*i).max(1);
        let mut dx = vec![0f32; x.len()];
        for (((drow, row), srow), grow) in
            dx.chunks_exact_mut(2 * i).zip(x.chunks_exact(2 * i)).zip(s.chunks_exact(i)).zip(g.chunks_exact(i))
        {
            let (dgate, dup) = drow.split_at_mut(i);
            let (gate, up) = row.split_at(i);
            for j in 0..i {
                let (a, sv, gv) = (gate[j], srow[j], grow[j]);
                dgate[j] = gv * up[j] * gelu_grad(a, sv);
                dup[j] = gv * a * sv;
            }
        }
        [Some(dx)]
    }
}

/// Gemma RMSNorm over the last axis, `x·rsqrt(mean(x²) + eps)·(1 + scale)`; saves the
/// per-row `rsqrt`.
#[derive(Clone, Debug)]
struct RmsNorm {
    eps: f32,
}

impl Kernel<2> for RmsNorm {
    type Saved = Arc<Vec<f32>>;

    fn forward(
        &self,
        [x, scale]: [&[f32]; 2],
        [shape, _]: [&[usize]; 2],
        track: bool,
    ) -> (Vec<f32>, Vec<usize>, Option<Self::Saved>) {
        let w = scale.len().max(1);
        let s1: Vec<f32> = scale.iter().map(|&s| s + 1.0).collect();
        let mut inv = Vec::with_capacity(x.len() / w);
        let mut y = Vec::with_capacity(x.len());
        for row in x.chunks_exact(w) {
            let ms = row.iter().map(|&v| v * v).sum::<f32>() / w as f32;
            let r = 1.0 / (ms + self.eps).sqrt();
            inv.push(r);
            y.extend(row.iter().zip(&s1).map(|(&v, &s)| v * r * s));
        }
        (y, shape.to_vec(), track.then(|| Arc::new(inv)))
    }

    fn backward(
        &self,
        inv: &Self::Saved,
        [x, scale]: [&[f32]; 2],
        g: &[f32],
        need: [bool; 2],
    ) -> [Option<Vec<f32>>; 2] {
        let w = scale.len().max(1);
        let s1: Vec<f32> = scale.iter().map(|&s| s + 1.0).collect();
        let mut dx = vec![0f32; if need[0] { x.len() } else { 0 }];
        let mut ds = vec![0f32; w];
        for (r, (row, grow)) in x.chunks_exact(w).zip(g.chunks_exact(w)).enumerate() {
            let iv = inv[r];
            if need[0] {
                // d/dx of x·r·s with r = (mean x² + eps)^-½: r·h − x·r³·mean(h·x), h = g·s
                let dot = row.iter().zip(grow).zip(&s1).map(|((&v, &gv), &s)| v * gv * s).sum::<f32>() / w as f32;
                let c = iv * iv * iv * dot;
                let d = &mut dx[r * w..(r + 1) * w];
                for j in 0..w {
                    d[j] = iv * grow[j] * s1[j] - row[j] * c;
                }
            }
            for j in 0..w {
                ds[j] += grow[j] * row[j] * iv;
            }
        }
        [need[0].then_some(dx), need[1].then_some(ds)]
    }
}

/// Split-half RoPE tables `[Bp, T, heads, hd]` (see `backbone::rope_tables`).
#[derive(Debug)]
pub(crate) struct Rope {
    /// `cos` rows (query scale folded in, 1 for value heads).
    pub cos: Vec<f32>,
    /// Signed `sin` rows (0 for value heads).
    pub sin: Vec<f32>,
    /// 1 (shared by the batch) or the batch size.
    pub bp: usize,
}

/// Multi-query attention core on a fused projection `[B, T, (hq + 2·kvh)·hd]` (query heads,
/// then the K and V heads): RoPE (or a plain query scale), `softmax(q·kᵀ + bias)·v` with query
/// head `h` reading KV head `h / (hq / kvh)`; output `[B, T, hq·hd]`. Works head-major inside,
/// so every product is one strided batched `flex` matmul; saves the rotated projection and the
/// attention weights.
#[derive(Clone, Debug)]
struct Attention {
    t: usize,
    hq: usize,
    kvh: usize,
    hd: usize,
    rope: Option<Arc<Rope>>,
    q_scale: f32,
    /// `[B, T, T]` additive bias.
    bias: Option<Arc<Vec<f32>>>,
}

fn view<const R: usize>(t: &FlexTensor, shape: [usize; R], strides: [usize; R], offset: usize) -> FlexTensor {
    let strides = strides.iter().map(|&s| s as isize).collect();
    t.clone().with_layout(Layout::new(Shape::from(shape.to_vec()), strides, offset))
}

fn matmul(a: FlexTensor, b: FlexTensor) -> FlexTensor {
    contiguous(Flex::float_matmul(a, b))
}

impl Attention {
    fn heads(&self) -> usize {
        self.hq + 2 * self.kvh
    }

    /// Rotates (or scales) one head row `src → dst`, or its gradient back (`inverse`).
    fn rotate(&self, b: usize, t: usize, h: usize, src: &[f32], dst: &mut [f32], inverse: bool) {
        let hd = self.hd;
        match &self.rope {
            Some(r) => {
                let bb = if r.bp == 1 { 0 } else { b };
                let at = ((bb * self.t + t) * self.heads() + h) * hd;
                let (cos, sin) = (&r.cos[at..at + hd], &r.sin[at..at + hd]);
                let half = hd / 2;
                for c in 0..hd {
                    let o = (c + half) % hd;
                    // forward: x·cos + swap(x)·sin; backward: g·cos + swap(g·sin)
                    dst[c] =
                        if inverse { src[c] * cos[c] + src[o] * sin[o] } else { src[c] * cos[c] + src[o] * sin[c] };
                }
            }
            None => {
                let s = if h < self.hq { self.q_scale } else { 1.0 };
                for c in 0..hd {
                    dst[c] = if h < self.hq { src[c] * s } else { src[c] };
                }
            }
        }
    }

    /// Views `[B, kvh, rows, cols]` of the head-major `[B, heads, T, hd]` buffer.
    fn q_view(&self, r: &FlexTensor, b: usize) -> FlexTensor {
        let (t, hd, g) = (self.t, self.hd, self.hq / self.kvh);
        view(r, [b, self.kvh, g * t, hd], [self.heads() * t * hd, g * t * hd, hd, 1], 0)
    }

    fn kv_view(&self, r: &FlexTensor, b: usize, first: usize, transposed: bool) -> FlexTensor {
        let (t, hd) = (self.t, self.hd);
        let bs = self.heads() * t * hd;
        if transposed {
            view(r, [b, self.kvh, hd, t], [bs, t * hd, 1, hd], first * t * hd)
        } else {
            view(r, [b, self.kvh, t, hd], [bs, t * hd, hd, 1], first * t * hd)
        }
    }

    /// `[B, kvh, T, G·T]`: the weights `[B, hq, T, T]` transposed per KV head.
    fn weights_t(&self, p: &FlexTensor, b: usize) -> FlexTensor {
        let (t, g) = (self.t, self.hq / self.kvh);
        view(p, [b, self.kvh, t, g * t], [self.hq * t * t, g * t * t, 1, t], 0)
    }
}

impl Kernel<1> for Attention {
    type Saved = (FlexTensor, FlexTensor);

    fn forward(
        &self,
        [x]: [&[f32]; 1],
        [shape]: [&[usize]; 1],
        track: bool,
    ) -> (Vec<f32>, Vec<usize>, Option<Self::Saved>) {
        let (t, hd, hq, heads) = (self.t, self.hd, self.hq, self.heads());
        let b = shape.first().copied().unwrap_or(0);
        let mut r = vec![0f32; x.len()];
        r.par_chunks_mut(heads * t * hd).enumerate().for_each(|(bi, rb)| {
            for ti in 0..t {
                for h in 0..heads {
                    let src = &x[((bi * t + ti) * heads + h) * hd..][..hd];
                    self.rotate(bi, ti, h, src, &mut rb[(h * t + ti) * hd..][..hd], false);
                }
            }
        });
        let r = flex(r, Shape::from(vec![b, heads, t, hd]));
        let scores = matmul(self.q_view(&r, b), self.kv_view(&r, b, hq, true));
        let s = f32s(&scores);
        let mut p = vec![0f32; s.len()];
        p.par_chunks_mut(hq * t * t).zip(s.par_chunks(hq * t * t)).enumerate().for_each(|(bi, (pb, sb))| {
            for (row, (pr, sr)) in pb.chunks_exact_mut(t).zip(sb.chunks_exact(t)).enumerate() {
                let i = row % t;
                match &self.bias {
                    Some(bias) => {
                        for ((pv, &sv), &bv) in pr.iter_mut().zip(sr).zip(&bias[(bi * t + i) * t..][..t]) {
                            *pv = sv + bv;
                        }
                    }
                    None => pr.copy_from_slice(sr),
                }
                let m = pr.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let mut sum = 0.0;
                for v in pr.iter_mut() {
                    *v = (*v - m).exp();
                    sum += *v;
                }
                for v in pr.iter_mut() {
                    *v /= sum;
                }
            }
        });
        let p = flex(p, Shape::from(vec![b, hq, t, t]));
        let g = hq / self.kvh;
        let pv = view(&p, [b, self.kvh, g * t, t], [hq * t * t, g * t * t, t, 1], 0);
        let ctx = matmul(pv, self.kv_view(&r, b, hq + self.kvh, false));
        // head-major [B, hq, T, hd] → [B, T, hq·hd]
        let c = f32s(&ctx);
        let mut out = vec![0f32; b * t * hq * hd];
        out.par_chunks_mut(t * hq * hd).enumerate().for_each(|(bi, ob)| {
            for h in 0..hq {
                for ti in 0..t {
                    ob[(ti * hq + h) * hd..][..hd].copy_from_slice(&c[((bi * hq + h) * t + ti) * hd..][..hd]);
                }
            }
        });
        (out, vec![b, t, hq * hd], track.then_some((r, p)))
    }

    fn backward(&self, (r, p): &Self::Saved, [x]: [&[f32]; 1], g: &[f32], _need: [bool; 1]) -> [Option<Vec<f32>>; 1] {
        let (t, hd, hq, kvh, heads) = (self.t, self.hd, self.hq, self.kvh, self.heads());
        let b = x.len() / (t * heads * hd).max(1);
        let gq = hq / kvh;
        // [B, T, hq·hd] → head-major [B, hq, T, hd]
        let mut dc = vec![0f32; g.len()];
        dc.par_chunks_mut(hq * t * hd).enumerate().for_each(|(bi, db)| {
            for h in 0..hq {
                for ti in 0..t {
                    db[(h * t + ti) * hd..][..hd].copy_from_slice(&g[((bi * t + ti) * hq + h) * hd..][..hd]);
                }
            }
        });
        let dc = flex(dc, Shape::from(vec![b, kvh, gq * t, hd]));
        let dp = matmul(dc.clone(), self.kv_view(r, b, hq + kvh, true));
        let dv = matmul(self.weights_t(p, b), dc);
        // softmax backward: dS = P·(dP − Σ P·dP)
        let (pw, dpw) = (f32s(p), f32s(&dp));
        let mut ds = vec![0f32; pw.len()];
        ds.par_chunks_mut(hq * t * t).zip(pw.par_chunks(hq * t * t)).zip(dpw.par_chunks(hq * t * t)).for_each(
            |((db, pb), gb)| {
                for ((dr, pr), gr) in db.chunks_exact_mut(t).zip(pb.chunks_exact(t)).zip(gb.chunks_exact(t)) {
                    let dot: f32 = pr.iter().zip(gr).map(|(&a, &b)| a * b).sum();
                    for ((d, &pv), &gv) in dr.iter_mut().zip(pr).zip(gr) {
                        *d = pv * (gv - dot);
                    }
                }
            },
        );
        let ds = flex(ds, Shape::from(vec![b, hq, t, t]));
        let dq =
            matmul(view(&ds, [b, kvh, gq * t, t], [hq * t * t, gq * t * t, t, 1], 0), self.kv_view(r, b, hq, false));
        let dk = matmul(self.weights_t(&ds, b), self.q_view(r, b));
        let (dq, dk, dv) = (f32s(&dq), f32s(&dk), f32s(&dv));
        let mut dx = vec![0f32; x.len()];
        dx.par_chunks_mut(t * heads * hd).enumerate().for_each(|(bi, db)| {
            for ti in 0..t {
                for h in 0..heads {
                    let src = if h < hq {
                        &dq[((bi * hq + h) * t + ti) * hd..][..hd]
                    } else if h < hq + kvh {
                        &dk[((bi * kvh + h - hq) * t + ti) * hd..][..hd]
                    } else {
                        &dv[((bi * kvh + h - hq - kvh) * t + ti) * hd..][..hd]
                    };
                    self.rotate(bi, ti, h, src, &mut db[(ti * heads + h) * hd..][..hd], true);
                }
            }
        });
        [Some(dx)]
    }
}

/// Whether `x` is an `f32` tensor the fused kernels take (on `flex`, autodiff or not).
pub(crate) fn on_flex<const D: usize>(x: &Tensor<D>) -> bool {
    match x.f32_on() {
        Some(true) => x.ad().is_some(),
        Some(false) => x.plain().is_some(),
        None => false,
    }
}

/// Fused [`crate::layers::gelu_tanh`].
pub(crate) fn gelu_tanh<const D: usize>(x: &Tensor<D>) -> Option<Tensor<D>> {
    run(Slices(Gelu), [x])
}

/// Fused `gelu_tanh(gate)·up` of `gu = [gate, up]` (last axis).
pub(crate) fn geglu<const D: usize>(gu: &Tensor<D>) -> Option<Tensor<D>> {
    if !gu.dims()[D - 1].is_multiple_of(2) {
        return None;
    }
    run(Slices(GeGlu), [gu])
}

/// Fused [`crate::layers::RmsNorm::forward`].
pub(crate) fn rms_norm<const D: usize>(x: &Tensor<D>, scale: &Tensor<1>, eps: f64) -> Option<Tensor<D>> {
    if x.dims()[D - 1] != scale.dims()[0] {
        return None;
    }
    run(Slices(RmsNorm { eps: eps as f32 }), [x, scale])
}

/// Fused attention core (see `Attention`): `qkv` is `[B, T, (hq + 2·kvh)·hd]`, `rope` tables
/// `[Bp, T, hq + 2·kvh, hd]` (`Bp` 1 or `B`; `None`: queries scaled by `q_scale`), `bias`
/// `[B, T, T]`. Returns `[B, T, hq·hd]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn attention(
    qkv: &Tensor<3>,
    (hq, kvh, hd): (usize, usize, usize),
    rope: Option<Arc<Rope>>,
    q_scale: f64,
    bias: Option<Arc<Vec<f32>>>,
) -> Option<Tensor<3>> {
    let [b, t, w] = qkv.dims();
    let heads = hq + 2 * kvh;
    if kvh == 0 || hd == 0 || !hq.is_multiple_of(kvh) || w != heads * hd {
        return None;
    }
    if let Some(r) = &rope {
        let rows = t * heads * hd;
        if (r.bp != 1 && r.bp != b) || r.cos.len() != r.bp * rows || r.sin.len() != r.bp * rows || hd % 2 != 0 {
            return None;
        }
    }
    if bias.as_ref().is_some_and(|bias| bias.len() != b * t * t) {
        return None;
    }
    run(Slices(Attention { t, hq, kvh, hd, rope, q_scale: q_scale as f32, bias }), [qkv])
}

/// `y = x·W (+ b)` on the last axis of `x` (`W` `[in, out]`, burn's layout): one node instead
/// of reshape, matmul, broadcast add and reshape, and one product per gradient.
#[derive(Clone, Debug)]
struct Linear;

impl Linear {
    fn rows(x: &FlexTensor) -> (usize, usize) {
        let dims = x.layout().shape().to_vec();
        let din = dims.last().copied().unwrap_or(1);
        (dims.iter().product::<usize>() / din.max(1), din)
    }
}

impl<const N: usize> TensorKernel<N> for Linear {
    type Saved = ();

    fn forward(&self, x: [&FlexTensor; N], track: bool) -> (FlexTensor, Option<()>) {
        let (input, w) = (x[0], x[1]);
        let (rows, din) = Self::rows(input);
        let dout = w.layout().shape().to_vec()[1];
        let y = Flex::float_matmul(input.reshape(Shape::from(vec![rows, din])), w.clone());
        let y = match x.get(2) {
            Some(b) => Flex::float_add(y, b.reshape(Shape::from(vec![1, dout]))),
            None => y,
        };
        let mut shape = input.layout().shape().to_vec();
        if let Some(l) = shape.last_mut() {
            *l = dout;
        }
        (contiguous(y).reshape(Shape::from(shape)), track.then_some(()))
    }

    fn backward(&self, _: &(), x: [&FlexTensor; N], g: FlexTensor, need: [bool; N]) -> [Option<FlexTensor>; N] {
        let (input, w) = (x[0], x[1]);
        let (rows, din) = Self::rows(input);
        let dout = w.layout().shape().to_vec()[1];
        let g = contiguous(g).reshape(Shape::from(vec![rows, dout]));
        let x2 = input.reshape(Shape::from(vec![rows, din]));
        std::array::from_fn(|i| {
            if !need[i] {
                return None;
            }
            Some(match i {
                0 => {
                    contiguous(Flex::float_matmul(g.clone(), w.transpose(0, 1))).reshape(input.layout().shape().clone())
                }
                1 => Flex::float_matmul(x2.transpose(0, 1), g.clone()),
                _ => Flex::float_sum_dim(g.clone(), 0).reshape(Shape::from(vec![dout])),
            })
        })
    }
}

/// LeakyReLU (`x < 0 → slope·x`, as burn's `leaky_relu`).
#[derive(Clone, Debug)]
struct LeakyRelu {
    slope: f32,
}

impl Kernel<1> for LeakyRelu {
    type Saved = ();

    fn forward(&self, [x]: [&[f32]; 1], [shape]: [&[usize]; 1], track: bool) -> (Vec<f32>, Vec<usize>, Option<()>) {
        let y = x.iter().map(|&v| if v < 0.0 { v * self.slope } else { v }).collect();
        (y, shape.to_vec(), track.then_some(()))
    }

    fn backward(&self, _: &(), [x]: [&[f32]; 1], g: &[f32], _need: [bool; 1]) -> [Option<Vec<f32>>; 1] {
        [Some(x.iter().zip(g).map(|(&v, &gv)| if v < 0.0 { gv * self.slope } else { gv }).collect())]
    }
}

/// Fused `x·W + b` over the last axis (`W` `[in, out]`).
pub(crate) fn linear<const D: usize>(x: &Tensor<D>, w: &Tensor<2>, b: Option<&Tensor<1>>) -> Option<Tensor<D>> {
    let [din, dout] = w.dims();
    if x.dims()[D - 1] != din || b.is_some_and(|b| b.dims()[0] != dout) {
        return None;
    }
    match b {
        Some(b) => run(Linear, [x as &dyn Input, w, b]),
        None => run(Linear, [x as &dyn Input, w]),
    }
}

/// Fused [`burn::tensor::activation::leaky_relu`].
pub(crate) fn leaky_relu<const D: usize>(x: &Tensor<D>, slope: f64) -> Option<Tensor<D>> {
    run(Slices(LeakyRelu { slope: slope as f32 }), [x])
}

#[cfg(test)]
mod tests {
    use burn::tensor::activation::softmax;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::backbone::{MASKED, PlainAttention};
    use crate::layers::{RmsNorm as Norm, geglu_ops, gelu_tanh_ops};

    fn dev() -> Device {
        Device::flex().autodiff()
    }

    fn rand_vec(n: usize, seed: u64, scale: f32) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n).map(|_| rng.random_range(-scale..scale)).collect()
    }

    fn rand<const D: usize>(shape: [usize; D], seed: u64, scale: f32, device: &Device) -> Tensor<D> {
        let v = rand_vec(shape.iter().product(), seed, scale);
        Tensor::<1>::from_floats(v.as_slice(), device).reshape(shape)
    }

    fn vals<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
        t.to_data().try_to_vec::<f32>().unwrap_or_default()
    }

    fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
        assert!(!a.is_empty(), "{what}: nothing to compare");
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-3);
        let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(worst <= tol * scale, "{what}: max |Δ| {worst} vs scale {scale}");
    }

    /// Output and input gradients of `f` under the loss `Σ f(x)·w` (random `w`).
    fn value_and_grads<const D: usize, const E: usize>(
        inputs: &[Tensor<D>],
        f: impl Fn(&[Tensor<D>]) -> Tensor<E>,
    ) -> (Vec<f32>, Vec<Vec<f32>>) {
        let xs: Vec<Tensor<D>> = inputs.iter().map(|t| t.clone().detach().require_grad()).collect();
        let y = f(&xs);
        let w = rand(y.dims(), 99, 1.0, &y.device());
        let grads = (y.clone() * w).sum().backward();
        let gs = xs.iter().map(|x| x.grad(&grads).map(|g| vals(&g)).unwrap_or_default()).collect();
        (vals(&y), gs)
    }

    /// A one-input fused op against its plain-ops reference: values to 1e-6, gradients to 1e-5.
    fn check_unary<const D: usize>(
        x: Tensor<D>,
        fused: impl Fn(&Tensor<D>) -> Option<Tensor<D>>,
        plain: impl Fn(Tensor<D>) -> Tensor<D>,
        what: &str,
    ) {
        let (yf, gf) = value_and_grads(std::slice::from_ref(&x), |x| fused(&x[0]).expect("fused op on flex"));
        let (yp, gp) = value_and_grads(&[x], |x| plain(x[0].clone()));
        assert_close(&yf, &yp, 1e-6, &format!("{what} value"));
        assert_close(&gf[0], &gp[0], 1e-5, &format!("{what} grad"));
    }

    #[test]
    fn gelu_matches_plain_ops_and_gradients() {
        check_unary(rand([6, 40], 1, 4.0, &dev()), gelu_tanh, gelu_tanh_ops, "gelu");
    }

    #[test]
    fn geglu_matches_plain_ops_and_gradients() {
        check_unary(rand([2, 5, 24], 2, 3.0, &dev()), geglu, geglu_ops, "geglu");
    }

    #[test]
    fn rms_norm_matches_plain_ops_and_gradients() {
        let d = dev();
        let mut norm = Norm::new(16, &d);
        norm.scale = burn::module::Param::from_tensor(rand([16], 3, 0.5, &d));
        let x = rand([3, 7, 16], 4, 2.0, &d);
        let scale = norm.scale.val();
        let run_both = |fused_path: bool| {
            let xs = (x.clone().detach().require_grad(), scale.clone().detach().require_grad());
            let y: Tensor<3> = if fused_path {
                rms_norm(&xs.0, &xs.1, norm.eps).expect("fused rmsnorm on flex")
            } else {
                let n = Norm { scale: burn::module::Param::from_tensor(xs.1.clone()), eps: norm.eps };
                n.forward_ops(xs.0.clone())
            };
            let w = rand(y.dims(), 98, 1.0, &d);
            let grads = (y.clone() * w).sum().backward();
            let gx = xs.0.grad(&grads).map(|g| vals(&g)).unwrap_or_default();
            let gs = xs.1.grad(&grads).map(|g| vals(&g)).unwrap_or_default();
            (vals(&y), gx, gs)
        };
        let (yf, gxf, gsf) = run_both(true);
        let (yp, gxp, gsp) = run_both(false);
        assert_close(&yf, &yp, 1e-6, "rmsnorm value");
        assert_close(&gxf, &gxp, 1e-5, "rmsnorm dx");
        assert_close(&gsf, &gsp, 1e-5, "rmsnorm dscale");
    }

    /// Random RoPE-like tables and a mask with some keys masked out per sample.
    fn setup(b: usize, t: usize, heads: usize, hd: usize, bp: usize) -> (Arc<Rope>, Vec<f32>) {
        let n = bp * t * heads * hd;
        let rope = Rope { cos: rand_vec(n, 5, 1.0), sin: rand_vec(n, 6, 1.0), bp };
        let mut bias = vec![0f32; b * t * t];
        for s in 0..b {
            for q in 0..t {
                for k in 0..t {
                    if (k + s) % 3 == 0 && k != q {
                        bias[(s * t + q) * t + k] = MASKED;
                    }
                }
            }
        }
        (Arc::new(rope), bias)
    }

    fn check_attention(b: usize, t: usize, hq: usize, kvh: usize, hd: usize, bp: usize) {
        let d = dev();
        let heads = hq + 2 * kvh;
        let (rope, bias) = setup(b, t, heads, hd, bp);
        let bias_t = Tensor::<1>::from_floats(bias.as_slice(), &d).reshape([b, 1, t, t]);
        let x = rand([b, t, heads * hd], 7, 1.5, &d);
        let bias = Arc::new(bias);
        let (yf, gf) = value_and_grads(std::slice::from_ref(&x), |x| {
            attention(&x[0], (hq, kvh, hd), Some(rope.clone()), 1.0, Some(bias.clone())).expect("fused attention")
        });
        let plain = PlainAttention::new(&rope, &bias_t, (b, t, hq, kvh, hd), &d);
        let (yp, gp) = value_and_grads(&[x], |x| plain.forward(x[0].clone()));
        let what = format!("attention b{b} t{t} hq{hq} kvh{kvh} bp{bp}");
        assert_close(&yf, &yp, 1e-5, &format!("{what} value"));
        assert_close(&gf[0], &gp[0], 1e-4, &format!("{what} grad"));
    }

    #[test]
    fn attention_matches_plain_ops_and_gradients() {
        check_attention(3, 7, 2, 1, 4, 1); // MQA, shared positions
        check_attention(2, 5, 4, 2, 6, 2); // GQA, per-sample positions
        check_attention(2, 6, 2, 2, 4, 1); // MHA
    }

    #[test]
    fn attention_without_rope_matches_scaled_softmax() {
        let d = dev();
        let (b, t, h, hd) = (2, 5, 2, 4);
        let x = rand([b, t, 3 * h * hd], 8, 1.5, &d);
        let scale = 0.5f64;
        let (yf, gf) = value_and_grads(std::slice::from_ref(&x), |x| {
            attention(&x[0], (h, h, hd), None, scale, None).expect("fused")
        });
        let (yp, gp) = value_and_grads(&[x], |x| {
            let split = |i: usize| x[0].clone().narrow(2, i * h * hd, h * hd).reshape([b, t, h, hd]).swap_dims(1, 2);
            let (q, k, v) = (split(0).mul_scalar(scale), split(1), split(2));
            softmax(q.matmul(k.swap_dims(2, 3)), 3).matmul(v).swap_dims(1, 2).reshape([b, t, h * hd])
        });
        assert_close(&yf, &yp, 1e-5, "attention (no rope) value");
        assert_close(&gf[0], &gp[0], 1e-4, "attention (no rope) grad");
    }

    #[test]
    fn linear_matches_burn_linear_and_gradients() {
        let d = dev();
        for bias in [true, false] {
            let l = burn::nn::LinearConfig::new(12, 5).with_bias(bias).init(&d);
            let x = rand([3, 4, 12], 10, 2.0, &d);
            let grads_of = |fused_path: bool| {
                let x = x.clone().detach().require_grad();
                let y = if fused_path {
                    let b = l.bias.as_ref().map(|b| b.val());
                    linear(&x, &l.weight.val(), b.as_ref()).expect("fused linear")
                } else {
                    crate::layers::linear_ops(&l, x.clone())
                };
                let w = rand(y.dims(), 97, 1.0, &d);
                let grads = (y.clone() * w).sum().backward();
                let gx = x.grad(&grads).map(|g| vals(&g)).unwrap_or_default();
                let gw = l.weight.val().grad(&grads).map(|g| vals(&g)).unwrap_or_default();
                let gb = l.bias.as_ref().and_then(|b| b.val().grad(&grads)).map(|g| vals(&g));
                (vals(&y), gx, gw, gb)
            };
            let (yf, gxf, gwf, gbf) = grads_of(true);
            let (yp, gxp, gwp, gbp) = grads_of(false);
            assert_close(&yf, &yp, 1e-6, "linear value");
            assert_close(&gxf, &gxp, 1e-6, "linear dx");
            assert_close(&gwf, &gwp, 1e-6, "linear dW");
            assert_eq!(gbf.is_some(), bias);
            if let (Some(a), Some(b)) = (gbf, gbp) {
                assert_close(&a, &b, 1e-6, "linear db");
            }
        }
    }

    #[test]
    fn leaky_relu_matches_plain_ops_and_gradients() {
        let x = rand([5, 9], 11, 2.0, &dev());
        let (yf, gf) = value_and_grads(std::slice::from_ref(&x), |x| leaky_relu(&x[0], 0.01).expect("fused"));
        let (yp, gp) = value_and_grads(&[x], |x| burn::tensor::activation::leaky_relu(x[0].clone(), 0.01));
        assert_eq!(yf, yp);
        assert_eq!(gf, gp);
    }

    #[test]
    fn untracked_and_plain_devices_give_the_same_values() {
        let x = rand([4, 10], 9, 3.0, &Device::flex());
        let xa = rand([4, 10], 9, 3.0, &dev());
        let y = gelu_tanh(&x).expect("plain flex");
        let ya = gelu_tanh(&xa).expect("autodiff flex, untracked");
        assert_eq!(vals(&y), vals(&ya));
        assert_close(&vals(&y), &vals(&gelu_tanh_ops(x)), 1e-6, "plain flex gelu");
    }
}
