//! Cross-backend numerics (features `ndarray` and `wgpu`): the tiny policy's forward pass, flow-matching
//! loss, parameter gradients, one cotraining step (Adam, clipping) and a sampled action chunk agree on
//! `flex` (the fused kernels of `trihands_policy`'s `fused` module), `ndarray` and `wgpu` (both run the
//! plain burn ops), in f32.
//!
//! Run with `cargo test -p trihands-policy --features ndarray,wgpu --test backends`. Without a GPU, wgpu
//! runs on Mesa's lavapipe (software Vulkan, `scripts/install-vulkan-deps.sh`); when no wgpu adapter can
//! be opened the test fails (it never skips). The configuration is `PolicyConfig::tiny` with 16 px wrist
//! images: at its own 8 px the wrist position embeddings are bicubically interpolated, and burn 0.22 has
//! that backward pass on flex only (the trainer refuses it elsewhere, which the test also checks).
//!
//! # Tolerance
//!
//! Every value is compared elementwise as `|x − y| ≤ RTOL·|y| + RTOL·max|y|`, the maximum taken over the
//! tensor, with `RTOL = 1e-4`. The floor is relative to the tensor's scale, not to the element:
//! the backends sum the same products in different orders (blocked GEMMs, tree reductions, the fused
//! kernels' own loops), so an element's rounding error is about `√K·ε_f32·(size of the summands)`, and
//! for an element that is a near-cancelling sum (most gradient entries) that is far larger than the
//! element itself. With `ε_f32 ≈ 1.2e-7` and the tiny model's reductions (`K` ≤ a few hundred) that is
//! ~1e-6 of the tensor's scale; `1e-4` leaves two orders of margin, and is still small enough to catch a
//! wrong kernel (a wrong sign, scale, mask or transposition moves elements by ~100 % of the scale). The
//! parameters after the step are compared through their update `θ₁ − θ₀` (the same `θ₀` on every
//! backend), so the floor is relative to the step, not to the weights (which would hide it). Gradients and
//! updates get a second floor, `1e-4` of the largest gradient (update) of the whole model: the rounding
//! error of a gradient entry scales with the upstream gradients and activations of the backward pass, not
//! with the entry's own tensor, so a parameter whose gradient is small (a deep projection, a residual
//! branch) or zero in exact arithmetic (SigLIP's key biases, by the softmax's shift invariance) carries
//! errors at the model's scale (observed: gradients within 3e-7 of it; updates within 2.4e-5, the f32
//! spacing of the weights they are added to). Updates also get one f32 spacing of their weight per backend,
//! since each backend rounds `θ₁` to f32 (see [`compare_named`]). The step uses Adam with `ε = 1`: Adam's first update is
//! `lr·g/(|g| + ε)`, with the usual `ε = 1e-8` about `lr·sign(g)`, which amplifies a rounding difference in a near-zero gradient entry into
//! a `2·lr` jump — a property of Adam, not of a backend; with `ε = 1` the update is smooth in `g` and
//! still exercises the moments, bias correction, clipping and both parameter groups.
//! The largest differences seen are printed (`--nocapture`).

use std::panic::{AssertUnwindSafe, catch_unwind};

use trihands_policy::batch::PolicyStats;
use trihands_policy::burn::module::{Module, ModuleVisitor, Param};
use trihands_policy::burn::optim::GradientsParams;
use trihands_policy::burn::prelude::*;
use trihands_policy::device::parse_device;
use trihands_policy::synthetic::SyntheticTask;
use trihands_policy::train::{StepLog, flow_loss, step_rng};
use trihands_policy::{Embodiment, Policy, PolicyConfig, TrainBatch, TrainConfig, Trainer};

/// Relative tolerance, and the floor as a fraction of the tensor's largest magnitude.
const RTOL: f32 = 1e-4;
/// Gradients and updates: a further floor, as a fraction of the largest value of any parameter's.
const GLOBAL: f32 = 1e-4;

/// Named float tensors of a module (module path and index → host values).
#[derive(Default)]
struct Collect<'a> {
    grads: Option<&'a GradientsParams>,
    path: Vec<String>,
    out: Vec<(String, Vec<f32>)>,
}

impl ModuleVisitor for Collect<'_> {
    fn enter_module(&mut self, name: &str, _container_type: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let values = match self.grads {
            Some(g) => match g.get::<D>(param.id) {
                Some(t) => t,
                None => return,
            },
            None => param.val(),
        };
        let name = format!("{}#{}", self.path.join("."), self.out.len());
        self.out.push((name, values.try_into_vec_as::<f32>().expect("f32 tensor")));
    }
}

fn params(m: &impl Module) -> Vec<(String, Vec<f32>)> {
    let mut c = Collect::default();
    m.visit(&mut c);
    c.out
}

/// Everything one backend computes from the same inputs.
struct Run {
    name: &'static str,
    loss: Vec<f32>,
    latent: Vec<f32>,
    grads: Vec<(String, Vec<f32>)>,
    log: StepLog,
    update: Vec<(String, Vec<f32>)>,
    /// The weights before the step, `θ₀` (the same on every backend).
    weights: Vec<(String, Vec<f32>)>,
    actions: Vec<f32>,
}

fn open(name: &'static str) -> Device {
    let device = parse_device(name).unwrap_or_else(|e| panic!("{name}: {e}"));
    // The first allocation opens the backend (wgpu: the adapter); report a missing driver plainly.
    let probe = catch_unwind(AssertUnwindSafe(|| {
        Tensor::<1>::from_floats([1.0f32, 2.0].as_slice(), &device).sum().into_scalar::<f32>()
    }));
    match probe {
        Ok(v) => assert_eq!(v, 3.0, "{name}: 1 + 2"),
        Err(e) => panic!(
            "the {name} backend could not be opened (for wgpu without a GPU install lavapipe with \
             scripts/install-vulkan-deps.sh): {}",
            e.downcast_ref::<String>().map(String::as_str).or(e.downcast_ref::<&str>().copied()).unwrap_or("?")
        ),
    }
    device
}

fn train_config() -> TrainConfig {
    // One warmup step: the first step runs at the peak rates, so the update is not scaled down to noise.
    // Adam's ε = 1 (see the module docs): with the usual 1e-8 the first step is lr·g/(|g| + ε), about
    // lr·sign(g), which turns any rounding difference in a gradient entry near zero into a 2·lr jump.
    TrainConfig { steps: 4, batch_size: 4, warmup_steps: 1, seed: 21, epsilon: 1.0, ..TrainConfig::default() }
}

fn run(name: &'static str, c: &PolicyConfig, stats: &PolicyStats, batch: &TrainBatch) -> Run {
    let device = open(name);
    let t0 = std::time::Instant::now();
    eprintln!("{name}: wrist images {} px", c.wrist_image_size);
    // Seeded initialisation is drawn on the host: every backend starts from the same weights.
    let mut tr = Trainer::new(c.clone(), train_config(), stats.clone(), &device).expect("trainer");
    let before = params(&tr.model);
    let (loss, latent) = flow_loss(&tr.model, batch, stats, &mut step_rng(5, 0), tr.device()).expect("loss");
    let loss_v = loss.clone().try_into_vec_as::<f32>().expect("loss");
    let latent = latent.try_into_vec_as::<f32>().expect("latent");
    let grads = GradientsParams::from_grads(loss.backward(), &tr.model);
    let mut cg = Collect { grads: Some(&grads), ..Collect::default() };
    tr.model.visit(&mut cg);
    let mut task = SyntheticTask::new(c).expect("task");
    let log = tr.step(&mut task).expect("step");
    let update = params(&tr.model)
        .into_iter()
        .zip(before.clone())
        .map(|((name, after), (_, b))| (name, after.iter().zip(&b).map(|(a, b)| a - b).collect()))
        .collect();
    let obs = task.batch(Embodiment::Robot, 2, &mut step_rng(6, 0)).obs;
    let noise: Vec<f32> = trihands_policy::flow::gaussian(&mut step_rng(7, 0), 2 * c.horizon * c.robot.action_dim);
    let actions = Policy::from_trainer(&tr).act_with_noise(&obs, &noise).expect("act").actions;
    eprintln!("{name}: forward, backward, one step and a 10-step sample in {:.1?}", t0.elapsed());
    Run { name, loss: loss_v, latent, grads: cg.out, log, update, weights: before, actions }
}

/// Largest absolute and relative (to the tensor's largest magnitude) difference.
#[derive(Clone, Copy, Default)]
struct Diff {
    abs: f32,
    rel: f32,
}

/// Checks `x` against `y` with the tolerance of the module docs (plus an absolute `floor`); returns the largest
/// differences.
fn compare(what: &str, x: &[f32], y: &[f32], floor: f32) -> Diff {
    compare_elements(what, x, y, floor, &[])
}

/// [`compare`] with a further floor per element (`element_floor[i]`; empty: none).
fn compare_elements(what: &str, x: &[f32], y: &[f32], floor: f32, element_floor: &[f32]) -> Diff {
    assert_eq!(x.len(), y.len(), "{what}: length");
    let scale = y.iter().fold(0f32, |m, v| m.max(v.abs()));
    assert!(x.iter().chain(y).all(|v| v.is_finite()), "{what}: non-finite values");
    let mut d = Diff::default();
    for (i, (a, b)) in x.iter().zip(y).enumerate() {
        let e = (a - b).abs();
        let own = element_floor.get(i).copied().unwrap_or(0.0);
        assert!(e <= RTOL * b.abs() + RTOL * scale + floor + own, "{what}[{i}]: {a} vs {b} (tensor scale {scale})");
        d.abs = d.abs.max(e);
        if scale > 0.0 {
            d.rel = d.rel.max(e / scale);
        }
    }
    d
}

/// [`compare`] per tensor, with the floor [`GLOBAL`] × the largest magnitude of all of `y`'s tensors, and for
/// updates (`weights` = `θ₀`, else empty) one f32 spacing of the weight per backend: each stores `θ₁` rounded
/// to the nearest f32, so two correct backends' `θ₁ − θ₀` can differ by `ulp(θ₁) ≤ ε_f32·|θ₁|` however they
/// order the step's operations (burn's fused optimiser kernels round like flex, its unfused ops need not).
fn compare_named(
    what: &str,
    x: &[(String, Vec<f32>)],
    y: &[(String, Vec<f32>)],
    weights: &[(String, Vec<f32>)],
) -> Diff {
    assert_eq!(x.len(), y.len(), "{what}: tensor count");
    let global = y.iter().flat_map(|(_, v)| v).fold(0f32, |m, v| m.max(v.abs()));
    let mut d = Diff::default();
    for (k, ((nx, vx), (ny, vy))) in x.iter().zip(y).enumerate() {
        assert_eq!(nx, ny, "{what}: module order");
        let spacing: Vec<f32> = weights
            .get(k)
            .map(|(_, w)| w.iter().zip(vy).map(|(w, u)| 2.0 * f32::EPSILON * (w + u).abs()).collect())
            .unwrap_or_default();
        let e = compare_elements(&format!("{what} {nx}"), vx, vy, GLOBAL * global, &spacing);
        d.abs = d.abs.max(e.abs);
    }
    // Relative to the largest value of the whole model (per-tensor ratios are noise for the zero gradients).
    d.rel = d.abs / global.max(f32::MIN_POSITIVE);
    d
}

fn compare_runs(x: &Run, y: &Run) {
    let pair = format!("{} vs {}", x.name, y.name);
    let report = |what: &str, d: Diff| eprintln!("{pair}: {what:<9} max abs {:.2e}, max rel {:.2e}", d.abs, d.rel);
    report("loss", compare(&format!("{pair} loss"), &x.loss, &y.loss, 0.0));
    report("latents", compare(&format!("{pair} latents"), &x.latent, &y.latent, 0.0));
    report("grads", compare_named(&format!("{pair} grad"), &x.grads, &y.grads, &[]));
    let logs = |l: &StepLog| [l.robot, l.human.unwrap_or(f64::NAN), l.total, l.grad_norm].map(|v| v as f32);
    report("step log", compare(&format!("{pair} step log"), &logs(&x.log), &logs(&y.log), 0.0));
    report("update", compare_named(&format!("{pair} update"), &x.update, &y.update, &y.weights));
    report("actions", compare(&format!("{pair} actions"), &x.actions, &y.actions, 0.0));
}

fn stats(c: &PolicyConfig, task: &SyntheticTask) -> PolicyStats {
    let batches: Vec<TrainBatch> =
        [Embodiment::Human, Embodiment::Robot].map(|e| task.batch(e, 64, &mut step_rng(3, e.index()))).into();
    PolicyStats {
        human: PolicyStats::from_batches(&batches, c, Embodiment::Human).expect("stats"),
        robot: PolicyStats::from_batches(&batches, c, Embodiment::Robot).expect("stats"),
    }
}

/// Every backend's run of `c`, after checking that flex's compares something: gradients of every parameter
/// group and a step that moves the weights.
fn runs(c: &PolicyConfig, names: &[&'static str]) -> Vec<Run> {
    let task = SyntheticTask::new(c).expect("task");
    let stats = stats(c, &task);
    let batch = task.batch(Embodiment::Robot, 4, &mut step_rng(4, 0));
    let out: Vec<Run> = names.iter().map(|n| run(n, c, &stats, &batch)).collect();
    let flex = &out[0];
    assert!(flex.grads.len() >= 20, "{} parameter gradients", flex.grads.len());
    assert!(flex.grads.iter().any(|(n, _)| n.starts_with("vision_tower")), "vision tower gradients");
    assert!(flex.grads.iter().any(|(n, _)| n.starts_with("backbone")), "backbone gradients");
    assert!(flex.update.iter().any(|(_, u)| u.iter().any(|v| *v != 0.0)), "the step moved nothing");
    out
}

/// The tiny configuration with 16 px wrist images (the training grid). With its own 8 px wrist images the
/// wrist position embeddings are bicubically interpolated, whose backward pass burn 0.22 has on flex only
/// (ndarray panics; wgpu: "Bicubic interpolation backward is not supported by JIT backend"): the trainer
/// refuses that configuration on ndarray and wgpu, which is checked here too.
#[test]
fn flex_ndarray_and_wgpu_agree_on_forward_loss_gradients_and_a_step() {
    let tiny = PolicyConfig::tiny();
    for name in ["ndarray", "wgpu"] {
        let refused = Trainer::new(tiny.clone(), train_config(), PolicyStats::identity(&tiny), &open(name));
        assert!(
            matches!(refused, Err(trihands_policy::PolicyError::Config(_))),
            "{name} trains interpolated embeddings"
        );
    }
    let mut c = tiny.clone();
    c.wrist_image_size = c.vision.image_size;
    let [flex, ndarray, wgpu]: [Run; 3] = runs(&c, &["flex", "ndarray", "wgpu"]).try_into().ok().expect("three runs");
    compare_runs(&ndarray, &flex);
    compare_runs(&wgpu, &flex);
    compare_runs(&wgpu, &ndarray);
}

/// The panic message of `f`, or `None` when it returns.
fn panic_of(f: impl FnOnce()) -> Option<String> {
    let e = catch_unwind(AssertUnwindSafe(f)).err()?;
    Some(e.downcast_ref::<String>().cloned().or(e.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default())
}

/// Why the trainer has no data-parallel mode (see the README's "Multi-device / multi-node"): burn 0.22.1's
/// gradient all-reduce (`burn::tensor::distributed`, used by burn-train's DDP strategy) runs on CUDA
/// (NCCL) and the remote backend only. On `flex` and `ndarray` the dispatch backend refuses to start the
/// gradient-sync server; on `wgpu` it starts, but cubecl's wgpu runtime has no device-to-device
/// transport, so the all-reduce itself panics. This test fails when a burn upgrade lifts either limit:
/// then the trainer can gain a data-parallel step built on burn's own collective.
#[test]
fn burn_collectives_are_unavailable_on_flex_ndarray_and_wgpu() {
    use trihands_policy::burn::tensor::distributed::{
        DistributedConfig, DistributedContext, ReduceOperation, all_reduce,
    };
    let config = || DistributedConfig { all_reduce_op: ReduceOperation::Mean };
    for name in ["flex", "ndarray"] {
        let d = open(name);
        let msg =
            panic_of(|| drop(DistributedContext::init(vec![d.clone().autodiff(), d.clone().autodiff()], config())))
                .unwrap_or_else(|| {
                    panic!("{name}: burn started a gradient-sync server; data-parallel training may now work")
                });
        assert!(msg.contains("not supported"), "{name}: {msg}");
        let t = Tensor::<1>::from_floats([1.0f32, 2.0].as_slice(), &d);
        let msg = panic_of(|| drop(all_reduce(t, ReduceOperation::Mean, vec![d.clone(), d.clone()]).resolve()))
            .unwrap_or_else(|| panic!("{name}: burn's all_reduce ran; data-parallel training may now work"));
        assert!(msg.contains("not supported"), "{name}: {msg}");
        eprintln!("{name}: {msg}");
    }
    // On wgpu the refusal is raised on cubecl's device thread, not on the caller: record every panic.
    let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::<String>::new()));
    let previous = std::panic::take_hook();
    let record = seen.clone();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .cloned()
            .or_else(|| info.payload().downcast_ref::<&str>().map(|s| s.to_string()))
            .unwrap_or_default();
        record.lock().map(|mut v| v.push(msg)).ok();
        previous(info);
    }));
    let d = open("wgpu");
    let t = Tensor::<1>::from_floats([1.0f32, 2.0].as_slice(), &d);
    let caller = panic_of(|| {
        let r = all_reduce(t, ReduceOperation::Sum, vec![d.clone()]).resolve();
        r.try_into_vec_as::<f32>().ok();
    });
    drop(std::panic::take_hook());
    let seen = seen.lock().expect("panic log").clone();
    let msg = caller.into_iter().chain(seen).find(|m| m.contains("all_reduce"));
    let msg = msg.unwrap_or_else(|| panic!("wgpu: burn's all_reduce ran; data-parallel training may now work"));
    assert!(msg.contains("no transport between its devices"), "wgpu: {msg}");
    eprintln!("wgpu: {msg}");
}
