//! The training fast path: BatchNorm with batch statistics followed by the activation, and
//! the activation alone, each as one autodiff operation with a hand-written backward, on Flex.
//!
//! Why: burn records BN training as reductions and broadcasts and Mish as seven element-wise
//! ops, each a single-threaded pass over memory on Flex that also keeps its output for the
//! backward. Here the forward is two passes (channel statistics, then `act(x * scale + shift)`)
//! and the backward two (channel sums of the gradient, then the input gradient), split over the
//! cores, vectorised, and only the op's input is kept for the backward.
//!
//! The math, for `x: [B, C, ...]`, per channel over its `m = B * H * W` values, `xhat = (x - mean) *
//! istd`, `z = gamma * xhat + beta`, `y = act(z)`, `g = dy * act'(z)`:
//! `dbeta = sum g`, `dgamma = sum g xhat`, `dx = gamma istd (g - dbeta / m - xhat dgamma / m)`.
//! Statistics are burn's: the biased variance both normalises and feeds the running variance.

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::checkpoint::{base::Checkpointer, strategy::CheckpointStrategy};
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{AutodiffBackend, Backend, Dispatch, Flex, backend_extension};
use burn::nn::BatchNorm;
use burn::prelude::*;
use burn::tensor::{DType, TensorData};
use rayon::prelude::*;
use std::mem::MaybeUninit;

use super::act_kind::ActKind;

/// True where the training fast path applies: f32 tensors on Flex with autodiff, unless the
/// environment sets `CITRUS_FUSED_TRAIN=0` (burn's ops instead: for A/B benchmarks).
pub fn applies<const D: usize>(x: &Tensor<D>) -> bool {
    static ENABLED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let enabled = FORCE
        .get()
        .unwrap_or_else(|| super::env_switch(&ENABLED, "CITRUS_FUSED_TRAIN"));
    let device = x.device();
    enabled && x.dtype() == DType::F32 && device.is_autodiff() && device.inner() == Device::flex()
}

thread_local! {
    static FORCE: std::cell::Cell<Option<bool>> = const { std::cell::Cell::new(None) };
}

/// Runs `f` with the training fast path switched on or off for this thread's calls (tests
/// comparing it with burn's ops inside one process).
pub fn with_fast_path<R>(on: bool, f: impl FnOnce() -> R) -> R {
    let before = FORCE.replace(Some(on));
    let out = f();
    FORCE.set(before);
    out
}

/// `act(bn(x))` with the batch's statistics, updating `bn`'s running statistics as burn's
/// `BatchNorm::forward` does in training. Callers check [`applies`] and that `bn` trains.
///
/// Shapes: `[B, C, ...]` -> `[B, C, ...]`.
pub fn bn_act<const D: usize>(x: Tensor<D>, bn: &BatchNorm, act: ActKind) -> Tensor<D> {
    let device = x.device();
    let (y, mean, var) = <Dispatch as TrainOps>::bn_act_train(
        x.into_dispatch(),
        bn.gamma.val().into_dispatch(),
        bn.beta.val().into_dispatch(),
        bn.epsilon,
        act,
    );
    let (mean, var) = (
        Tensor::<1>::from_dispatch(mean),
        Tensor::<1>::from_dispatch(var),
    );
    let m = bn.momentum;
    let running = |state: Tensor<1>, batch: Tensor<1>| {
        (state.to_device(&device).mul_scalar(1.0 - m) + batch.detach().mul_scalar(m)).detach()
    };
    bn.running_mean
        .update(running(bn.running_mean.value_sync(), mean));
    bn.running_var
        .update(running(bn.running_var.value_sync(), var));
    Tensor::from_dispatch(y)
}

/// `act(x)` as one op with its own backward. Callers check [`applies`].
pub fn act<const D: usize>(x: Tensor<D>, act: ActKind) -> Tensor<D> {
    Tensor::from_dispatch(<Dispatch as TrainOps>::act_train(x.into_dispatch(), act))
}

/// The two fused training ops as a backend extension (Flex, and Flex under autodiff).
#[backend_extension(Flex, Autodiff)]
pub trait TrainOps: Backend {
    /// BN with batch statistics, then `act`: returns `(y, batch mean, batch biased variance)`.
    fn bn_act_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
        act: ActKind,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// `act(x)` element-wise.
    fn act_train(x: FloatTensor<Self>, act: ActKind) -> FloatTensor<Self>;
}

impl TrainOps for Flex {
    fn bn_act_train(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        epsilon: f64,
        act: ActKind,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        let f = BnForward::run(&x, &gamma, &beta, epsilon, act);
        let c = f.mean.len();
        (f.y, vector(f.mean, c), vector(f.var, c))
    }

    fn act_train(x: FlexTensor, act: ActKind) -> FlexTensor {
        act_forward(&x, act)
    }
}

impl<C: CheckpointStrategy> TrainOps for Autodiff<Flex, C> {
    fn bn_act_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        epsilon: f64,
        act: ActKind,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        #[derive(Debug)]
        struct BnActBackward;

        impl Backward<Flex, 3> for BnActBackward {
            /// The op's input, gamma, beta, the batch mean and `1 / sqrt(var + eps)`, the act.
            type State = (
                FlexTensor,
                FlexTensor,
                FlexTensor,
                Vec<f32>,
                Vec<f32>,
                ActKind,
            );

            fn backward(
                self,
                ops: Ops<Self::State, 3>,
                grads: &mut Gradients,
                _: &mut Checkpointer,
            ) {
                let [node_x, node_gamma, node_beta] = ops.parents;
                let dy = grads.consume::<Flex>(&ops.node);
                let (x, gamma, beta, mean, istd, act) = ops.state;
                let (dx, dgamma, dbeta) = bn_act_backward(&x, dy, &gamma, &beta, &mean, &istd, act);
                if let Some(node) = node_x {
                    grads.register::<Flex>(node.id, dx);
                }
                if let Some(node) = node_gamma {
                    grads.register::<Flex>(node.id, dgamma);
                }
                if let Some(node) = node_beta {
                    grads.register::<Flex>(node.id, dbeta);
                }
            }
        }

        let prep = BnActBackward
            .prepare::<C>([x.node(), gamma.node(), beta.node()])
            .compute_bound()
            .stateful();
        let (x, gamma, beta) = (
            x.into_primitive(),
            gamma.into_primitive(),
            beta.into_primitive(),
        );
        let f = BnForward::run(&x, &gamma, &beta, epsilon, act);
        let c = f.mean.len();
        let (mean, var) = (vector(f.mean.clone(), c), vector(f.var, c));
        let y = match prep {
            OpsKind::Tracked(prep) => prep.finish((x, gamma, beta, f.mean, f.istd, act), f.y),
            OpsKind::UnTracked(prep) => prep.finish(f.y),
        };
        (y, Self::from_inner(mean), Self::from_inner(var))
    }

    fn act_train(x: FloatTensor<Self>, act: ActKind) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct ActBackward;

        impl Backward<Flex, 1> for ActBackward {
            type State = (FlexTensor, ActKind);

            fn backward(
                self,
                ops: Ops<Self::State, 1>,
                grads: &mut Gradients,
                _: &mut Checkpointer,
            ) {
                let [node_x] = ops.parents;
                let dy = grads.consume::<Flex>(&ops.node);
                let (x, act) = ops.state;
                if let Some(node) = node_x {
                    grads.register::<Flex>(node.id, act_backward(&x, dy, act));
                }
            }
        }

        let prep = ActBackward
            .prepare::<C>([x.node()])
            .compute_bound()
            .stateful();
        let x = x.into_primitive();
        let y = act_forward(&x, act);
        match prep {
            OpsKind::Tracked(prep) => prep.finish((x, act), y),
            OpsKind::UnTracked(prep) => prep.finish(y),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Kernels on contiguous f32 data, `[B, C, P]` with P the product of the trailing dims.

/// Planes (runs of `P` values of one channel) are processed in parallel tasks of at least this
/// many values, so small tensors stay on one thread.
const MIN_TASK: usize = 1 << 14;

/// `(B, C, P)` of a `[B, C, ...]` tensor.
fn bcp(x: &FlexTensor) -> (usize, usize, usize) {
    let dims = x.layout().shape().to_vec();
    let b = dims.first().copied().unwrap_or(1);
    let c = dims.get(1).copied().unwrap_or(1);
    (b, c, dims.iter().skip(2).product())
}

/// The f32 values of `x` in row-major order (copied only when not already laid out so).
pub(super) fn values(x: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    match x.as_slice::<f32>() {
        Some(v) => std::borrow::Cow::Borrowed(v),
        None => std::borrow::Cow::Owned(x.to_contiguous().as_slice::<f32>().unwrap().to_vec()),
    }
}

/// A contiguous Flex tensor owning `values`.
pub(super) fn tensor(values: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

fn vector(values: Vec<f32>, c: usize) -> FlexTensor {
    tensor(values, vec![c])
}

/// A buffer of `n` values for a kernel to write before anything reads it: fresh outputs skip
/// the zero-filling pass (`vec![0.0; n]` was 8 % of the training step, as memset).
pub(super) fn uninit(n: usize) -> Vec<MaybeUninit<f32>> {
    let mut v = Vec::with_capacity(n);
    // SAFETY: MaybeUninit needs no initialisation.
    unsafe { v.set_len(n) };
    v
}

/// [`uninit`]'s buffer once every value is written.
///
/// # Safety
/// The caller has written all `v.len()` values.
pub(super) unsafe fn assume_init(v: Vec<MaybeUninit<f32>>) -> Vec<f32> {
    let mut v = std::mem::ManuallyDrop::new(v);
    // SAFETY: same allocation, length and capacity; MaybeUninit<f32> has f32's layout and
    // every value is initialised (the caller's promise).
    unsafe { Vec::from_raw_parts(v.as_mut_ptr().cast::<f32>(), v.len(), v.capacity()) }
}

/// `dy` as a contiguous tensor owned alone, whose buffer the input gradient can overwrite (no
/// new buffer in the usual case: the gradient arrives owned).
fn owned(dy: FlexTensor) -> FlexTensor {
    let n = dy.layout().num_elements();
    let whole = dy.layout().start_offset() == 0 && dy.bytes().len() == n * 4;
    if dy.is_unique() && whole && dy.as_slice::<f32>().is_some() {
        return dy;
    }
    tensor(values(&dy).into_owned(), dy.layout().shape().to_vec())
}

/// Runs `f(channel, index of the plane, plane)` over every plane of `out` in parallel.
fn for_planes<T: Send>(
    out: &mut [T],
    c: usize,
    p: usize,
    f: impl Fn(usize, usize, &mut [T]) + Sync,
) {
    let p = p.max(1);
    out.par_chunks_mut(p)
        .with_min_len(MIN_TASK.div_ceil(p))
        .enumerate()
        .for_each(|(i, plane)| f(i % c, i, plane));
}

/// `f(channel)` for every channel, channels in parallel.
fn per_channel<T: Send>(c: usize, f: impl Fn(usize) -> T + Sync) -> Vec<T> {
    (0..c).into_par_iter().map(&f).collect()
}

/// BN with statistics `mean` and `istd` as `x * scale + shift` per channel.
fn affine(gamma: &[f32], beta: &[f32], mean: &[f32], istd: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let scale: Vec<f32> = gamma.iter().zip(istd).map(|(g, i)| g * i).collect();
    let shift = beta
        .iter()
        .zip(mean)
        .zip(&scale)
        .map(|((b, m), s)| b - m * s)
        .collect();
    (scale, shift)
}

/// The forward of `bn_act_train`: output and the statistics the backward and the running
/// averages need.
struct BnForward {
    y: FlexTensor,
    mean: Vec<f32>,
    var: Vec<f32>,
    istd: Vec<f32>,
}

impl BnForward {
    fn run(x: &FlexTensor, gamma: &FlexTensor, beta: &FlexTensor, eps: f64, act: ActKind) -> Self {
        let (b, c, p) = bcp(x);
        let xs = values(x);
        let (gamma, beta) = (values(gamma), values(beta));
        let m = (b * p) as f64;
        let plane = |bi: usize, ch: usize| &xs[(bi * c + ch) * p..][..p];
        let stats = per_channel(c, |ch| {
            let mean = (0..b).map(|bi| kernels::sum(plane(bi, ch))).sum::<f64>() / m;
            let var = (0..b)
                .map(|bi| kernels::sum_sq_dev(plane(bi, ch), mean as f32))
                .sum::<f64>()
                / m;
            (mean, var)
        });
        let mean: Vec<f32> = stats.iter().map(|s| s.0 as f32).collect();
        let var: Vec<f32> = stats.iter().map(|s| s.1 as f32).collect();
        let istd: Vec<f32> = stats
            .iter()
            .map(|s| (1.0 / (s.1 + eps).sqrt()) as f32)
            .collect();
        let (scale, shift) = affine(&gamma, &beta, &mean, &istd);
        let mut y = uninit(xs.len());
        for_planes(&mut y, c, p, |ch, i, out| {
            kernels::act_affine(act, &xs[i * p..][..out.len()], out, scale[ch], shift[ch])
        });
        // SAFETY: the planes cover `y`, and `act_affine` writes every value of its plane.
        let y = unsafe { assume_init(y) };
        let shape = x.layout().shape().to_vec();
        BnForward {
            y: tensor(y, shape),
            mean,
            var,
            istd,
        }
    }
}

fn bn_act_backward(
    x: &FlexTensor,
    dy: FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    mean: &[f32],
    istd: &[f32],
    act: ActKind,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let (b, c, p) = bcp(x);
    let xs = values(x);
    // dy's buffer becomes dx.
    let mut io = owned(dy);
    let dys = io.as_slice::<f32>().unwrap();
    let (gamma, beta) = (values(gamma), values(beta));
    let (scale, shift) = affine(&gamma, &beta, mean, istd);
    let at = |bi: usize, ch: usize| (bi * c + ch) * p;
    // dbeta = sum g, dgamma = sum g xhat.
    let sums = per_channel(c, |ch| {
        (0..b).fold((0.0f64, 0.0f64), |(sg, sgx), bi| {
            let o = at(bi, ch);
            let (g, gx) = kernels::grad_sums(
                act,
                &xs[o..o + p],
                &dys[o..o + p],
                scale[ch],
                shift[ch],
                mean[ch],
            );
            (sg + g, sgx + gx * istd[ch] as f64)
        })
    });
    let m = (b * p) as f64;
    for_planes(io.storage_mut::<f32>(), c, p, |ch, i, out| {
        let o = i * p;
        let (sg, sgx) = sums[ch];
        kernels::bn_input_grad(
            act,
            kernels::BnGrad {
                x: &xs[o..o + out.len()],
                scale: scale[ch],
                shift: shift[ch],
                mean: mean[ch],
                istd: istd[ch],
                mean_g: (sg / m) as f32,
                mean_gx: (sgx / m) as f32,
            },
            out,
        )
    });
    let dgamma = sums.iter().map(|s| s.1 as f32).collect();
    let dbeta = sums.iter().map(|s| s.0 as f32).collect();
    (io, vector(dgamma, c), vector(dbeta, c))
}

fn act_forward(x: &FlexTensor, act: ActKind) -> FlexTensor {
    let xs = values(x);
    let mut y = uninit(xs.len());
    for_planes(&mut y, 1, ACT_BLOCK, |_, i, out| {
        kernels::act_affine(act, &xs[i * ACT_BLOCK..][..out.len()], out, 1.0, 0.0)
    });
    // SAFETY: the blocks cover `y`, and `act_affine` writes every value of its block.
    tensor(unsafe { assume_init(y) }, x.layout().shape().to_vec())
}

/// `dx = dy * act'(x)`, written over dy's buffer.
fn act_backward(x: &FlexTensor, dy: FlexTensor, act: ActKind) -> FlexTensor {
    let xs = values(x);
    let mut io = owned(dy);
    for_planes(io.storage_mut::<f32>(), 1, ACT_BLOCK, |_, i, dx| {
        kernels::act_grad(act, &xs[i * ACT_BLOCK..][..dx.len()], dx)
    });
    io
}

/// Work unit of the activation-only op (no per-channel parameters).
const ACT_BLOCK: usize = 4096;

/// The inner loops (AVX-512, AVX2 or baseline x86-64, picked at run time).
#[cfg(target_arch = "x86_64")]
mod avx2;
mod kernels;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::conv::ConvBnActConfig;
    use burn::module::Param;
    use burn::tensor::Distribution;

    fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_into_vec_as::<f32>().unwrap()
    }

    fn close(what: &str, a: &[f32], b: &[f32], tol: f32) {
        assert_eq!(a.len(), b.len(), "{what}");
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= tol * scale,
                "{what} element {i}: {x} vs {y} (scale {scale})"
            );
        }
    }

    /// Output, running statistics and the gradients of x, gamma and beta equal burn's
    /// `BatchNorm::forward` (training) followed by burn's activation ops, for every activation,
    /// on a tensor split across threads, with a loss that weights every output differently.
    #[test]
    fn bn_act_matches_burns_ops_and_gradients() {
        let device = Device::flex().autodiff();
        // More than one parallel task; planes of 41 x 41 leave tails after the AVX2 kernels'
        // blocks of 8 and 16.
        let (b, c, h, w) = (4, 5, 41, 41);
        for act in ActKind::ALL {
            // Two BNs with equal parameters and their own running statistics.
            let make = || {
                let mut m = ConvBnActConfig::new(3, c).with_kernel(3).init(&device);
                let per = |v: [f32; 5]| Tensor::<1>::from_floats(v, &device);
                m.bn.gamma = Param::from_tensor(per([1.5, -0.5, 0.8, 2.0, 1.0]));
                m.bn.beta = Param::from_tensor(per([0.1, -1.0, 0.0, 3.0, -0.2]));
                m.bn
            };
            let (ours, theirs) = (make(), make());
            let x0 = Tensor::<4>::random([b, c, h, w], Distribution::Normal(0.5, 2.0), &device);
            let weights =
                Tensor::<4>::random([b, c, h, w], Distribution::Normal(0.0, 1.0), &device);
            let x_ours = x0.clone().detach().require_grad();
            let x_theirs = x0.detach().require_grad();
            assert!(applies(&x_ours));

            let y_ours = bn_act(x_ours.clone(), &ours, act);
            let y_theirs = act.forward_generic(theirs.forward(x_theirs.clone()));
            close(
                "y",
                &to_vec(y_ours.clone()),
                &to_vec(y_theirs.clone()),
                1e-5,
            );
            let g_ours = (y_ours * weights.clone()).sum().backward();
            let g_theirs = (y_theirs * weights).sum().backward();
            let grad = |t: &Tensor<4>, g| to_vec(t.grad(g).unwrap());
            close(
                "dx",
                &grad(&x_ours, &g_ours),
                &grad(&x_theirs, &g_theirs),
                2e-4,
            );
            for (name, p, q) in [
                ("dgamma", &ours.gamma, &theirs.gamma),
                ("dbeta", &ours.beta, &theirs.beta),
            ] {
                close(
                    name,
                    &to_vec(p.grad(&g_ours).unwrap()),
                    &to_vec(q.grad(&g_theirs).unwrap()),
                    2e-4,
                );
            }
            for (name, p, q) in [
                (
                    "running mean",
                    ours.running_mean.value(),
                    theirs.running_mean.value(),
                ),
                (
                    "running var",
                    ours.running_var.value(),
                    theirs.running_var.value(),
                ),
            ] {
                close(name, &to_vec(p), &to_vec(q), 1e-5);
            }
        }
    }

    /// A uniform value in [-1, 1) from `key`.
    fn hash_unit(key: u64) -> f64 {
        (citrus_core::hash::splitmix64(key) >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }

    /// Whole networks: the outputs and the gradient of the input image (which passes back
    /// through every layer) with the fast path equal to burn's ops, to within how far burn's
    /// own result moves under a 1e-6 change of the input, for a net of each family and the
    /// MobileNet backbone. (Running statistics: checked per block above.)
    #[test]
    fn whole_networks_match_burns_ops() {
        use crate::config::ModelConfig;
        use crate::detector::Detector;
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let device = Device::flex().autodiff();
        for name in ["ac-yolo-n", "ca-yolov7-n", "ca-yolov7-mobilenet"] {
            let cfg = ModelConfig::from_file(root.join(format!("configs/{name}.toml"))).unwrap();
            // Same weights and input in every run without the device's RNG, which the tests
            // running beside this one draw from too (the outcome is chaotic in the weights, see
            // below, so it must not change from run to run): kernels uniform in
            // +-1/sqrt(fan-in), biases in +-0.1, BN's constants kept, all from a hash.
            let mut weights = crate::weights::tensors_of(&Detector::new(&cfg, &device)).unwrap();
            for (k, t) in weights.iter_mut().enumerate() {
                let constant = t.values.iter().all(|&v| v == t.values[0]);
                let bound = match t.shape.len() {
                    1 if constant => continue,
                    1 => 0.1,
                    _ => 1.0 / (t.shape[1..].iter().product::<usize>() as f64).sqrt(),
                };
                for (i, v) in t.values.iter_mut().enumerate() {
                    *v = (bound * hash_unit((k as u64) << 32 | i as u64)) as f32;
                }
            }
            // 128 px: at 64 the stride-32 maps are 2x2 and batch statistics over 8 values
            // made the MobileNet's gradient move by 28 % under a 1e-6 nudge (a weak check).
            let side = 128;
            let n = 2 * 3 * side * side;
            let image: Vec<f32> = (0..n)
                .map(|i| (i as f32 * 0.37).sin() * 0.5 + 0.5)
                .collect();
            let step = |fast: bool, nudge: f32| {
                with_fast_path(fast, || {
                    let mut model = Detector::new(&cfg, &device);
                    crate::weights::apply(
                        &mut model,
                        weights.clone(),
                        crate::weights::OnMismatch::Fail,
                    )
                    .unwrap();
                    let img: Vec<f32> = image.iter().map(|v| v * (1.0 + nudge)).collect();
                    let x =
                        Tensor::<4>::from_data(TensorData::new(img, [2, 3, side, side]), &device);
                    let x = x.require_grad();
                    let outs = model.forward(x.clone());
                    // Read before the backward, which may reuse the maps' buffers.
                    let values: Vec<f32> = outs.iter().cloned().flat_map(to_vec).collect();
                    let loss = outs
                        .iter()
                        .enumerate()
                        .map(|(i, o)| (o.clone() * (i as f32 + 1.0)).sin().sum())
                        .reduce(|a, b| a + b)
                        .unwrap();
                    let grads = loss.backward();
                    let dx = to_vec(x.grad(&grads).unwrap());
                    (values, dx)
                })
            };
            let (fast, slow) = (step(true, 0.0), step(false, 0.0));
            // The floor: the farthest burn's own result moves when the image is scaled by
            // 1 +- 1e-6 or 1 + 2e-6. One nudge is one draw from a heavy-tailed spread (ReLU6's
            // kinks and max-pool ties flip a few units each time, batch statistics amplify
            // it): a single draw against randomly initialised weights failed on CI. Measured
            // over six weight draws: fast/floor at most 1.27.
            let nudged: Vec<_> = [1e-6, -1e-6, 2e-6].map(|e| step(false, e)).into();
            let rel = |a: &[f32], b: &[f32]| {
                let l2 = |v: &mut dyn Iterator<Item = f32>| {
                    v.map(|x| (x as f64).powi(2)).sum::<f64>().sqrt()
                };
                l2(&mut a.iter().zip(b).map(|(x, y)| x - y)) / l2(&mut b.iter().copied()).max(1e-12)
            };
            let outputs: Vec<&[f32]> = nudged.iter().map(|n| &n.0[..]).collect();
            let gradients: Vec<&[f32]> = nudged.iter().map(|n| &n.1[..]).collect();
            for (what, f, s, n) in [
                ("outputs", &fast.0, &slow.0, outputs),
                ("input gradient", &fast.1, &slow.1, gradients),
            ] {
                let got = rel(f, s);
                let floor = n.iter().map(|n| rel(n, s)).fold(0.0, f64::max);
                eprintln!("{name} {what}: relative L2 {got:.2e} (burn's floor {floor:.2e})");
                // A wrong or missing backward term gives O(1); 3x the floor leaves room for
                // the spread of the draws.
                assert!(
                    got <= (3.0 * floor).max(1e-3),
                    "{name} {what}: {got:.2e}, floor {floor:.2e}"
                );
            }
        }
    }

    /// The activation op's value and gradient equal burn's composed forms, extremes included.
    #[test]
    fn act_matches_burns_ops_and_gradients() {
        let device = Device::flex().autodiff();
        // Off the kinks (0, +-3, 6), where the subgradient is a convention (burn's and
        // PyTorch's differ at 0 for LeakyReLU; ours follows PyTorch's `x > 0`).
        let mut v: Vec<f32> = (0..20_000)
            .map(|i| (i as f32 - 10_000.0) * 2e-3 + 1e-4)
            .collect();
        v.extend([-1e4, -100.0, -30.0, 30.0, 100.0, 1e4]);
        for a in ActKind::ALL {
            let x = Tensor::<1>::from_floats(v.as_slice(), &device);
            let (p, q) = (x.clone().require_grad(), x.require_grad());
            let (yp, yq) = (act(p.clone(), a), a.forward_generic(q.clone()));
            close("y", &to_vec(yp.clone()), &to_vec(yq.clone()), 1e-6);
            let (gp, gq) = (yp.sum().backward(), yq.sum().backward());
            close(
                "dx",
                &to_vec(p.grad(&gp).unwrap()),
                &to_vec(q.grad(&gq).unwrap()),
                1e-5,
            );
        }
    }
}
