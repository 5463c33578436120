//! Gradient checks in f64 against central finite differences, (f(x + h·v) − f(x − h·v)) / 2h.
//!
//! Three levels, all on burn's `flex` CPU backend with autodiff and f64 tensors:
//! - **ops**: every burn primitive the layers are built from, with the options the layers use (convolution at
//!   7×7/2 pad 3, 3×3/1 pad 1, 3×3/2 pad 1 and 1×1/2, ReLU, max-pool 3×3/2 pad 1, BatchNorm's batch statistics,
//!   a bilinear ×2 from slices, channel concat, the SIREN sine layer, linear), each on tiny shapes, every element
//!   of every input checked;
//! - **loss**: [`mask_bce`] (cap region included), [`info_nce`], [`gather_queries`], every element;
//! - **member**: the net's own layers (src/nets/burn_net/layers.rs) composed, through the public
//!   [`BurnMember`]: the key nets (every parameter element) and the query net in BatchNorm eval and train mode
//!   (directional derivatives of the training loss w.r.t. the input and one tensor of each layer kind, stem to
//!   head, two objects).
//!
//! The layer functions themselves are `pub(crate)`; the member tests reach them through the public API.
//! Tolerances (stated; measured values are printed): ops and loss |g_ad − g_fd| ≤ 1e-7·max|g_fd| per input
//! with h = 1e-5 (1e-6 for the sine layers, whose ω₀ = 30 makes the truncation error larger); member level
//! |Δ| ≤ 1e-6·‖g‖ + 2e-8·|loss| (the rounding floor) with h = 1e-6, where a finite difference that disagrees
//! with itself at h/2 (a ReLU kink or max-pool switch inside ±h) is redrawn along another direction.

use crate::common;
use burn::tensor::activation::relu;
use burn::tensor::module::{conv2d, max_pool2d};
use burn::tensor::ops::{ConvOptions, MaxPoolOptions};
use burn::tensor::{DType, Device, Tensor, TensorData};
use posemble::nets::burn_net::{BnMode, BurnMember, ParamGroup};
use posemble::nets::init::init_member_with;
use posemble::nets::weights::NetShape;
use posemble::rng::CounterRng;
use posemble::train::loss::{gather_queries, info_nce, mask_bce};

/// Finite-difference step of the op and loss checks.
const H_OPS: f64 = 1e-5;
/// Step of the sine-layer checks: ω₀ = 30 (three times in the key net) makes the third derivative large, so a
/// smaller step keeps the truncation error (h²·f‴/6) under the tolerance.
const H_SIREN: f64 = 1e-6;
/// Op and loss tolerance, relative to the largest |gradient| of the input.
const TOL_OPS: f64 = 1e-7;
/// Finite-difference step of the member checks.
const H_MEMBER: f64 = 1e-6;
/// Member tolerance, relative to ‖gradient‖ of the tensor.
const TOL_MEMBER: f64 = 1e-6;
/// The member finite difference's rounding floor relative to |loss| at h = 1e-6 (measured ≈ 1e-9·|f|).
const FD_NOISE: f64 = 2e-8;

fn dev() -> Device {
    Device::flex().autodiff()
}

/// An f64 tensor on the autodiff device.
fn t64<const D: usize>(v: &[f64], shape: [usize; D]) -> Tensor<D> {
    Tensor::from_data(TensorData::new(v.to_vec(), shape), (&dev(), DType::F64))
}

/// The values of an f64 tensor (fails if the computation left f64).
fn host<const D: usize>(t: &Tensor<D>) -> Vec<f64> {
    t.to_data().try_to_vec::<f64>().unwrap_or_else(|e| panic!("not an f64 tensor: {e:?}"))
}

fn scalar(t: &Tensor<1>) -> f64 {
    let v = host(t);
    assert_eq!(v.len(), 1, "loss is not a scalar");
    v[0]
}

fn rand_vec(rng: &mut CounterRng, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n).map(|_| lo + (hi - lo) * rng.next_f64()).collect()
}

/// Uniform values with |v| in [gap, 1]: no ReLU kink within ±gap.
fn away_from_zero(rng: &mut CounterRng, n: usize, gap: f64) -> Vec<f64> {
    (0..n)
        .map(|_| {
            let m = gap + (1.0 - gap) * rng.next_f64();
            if rng.next_u32() & 1 == 0 {
                m
            } else {
                -m
            }
        })
        .collect()
}

/// Distinct values, pairwise ≥ 0.01 apart (no max-pool tie within ±h): a shuffled ramp.
fn distinct(rng: &mut CounterRng, n: usize) -> Vec<f64> {
    let mut v: Vec<f64> = (0..n).map(|i| 0.01 * i as f64 - 0.005 * n as f64).collect();
    for i in (1..n).rev() {
        v.swap(i, rng.below(i as u32 + 1) as usize);
    }
    v
}

/// Checks d f / d inputs[i][j] for every element of every input: autodiff against the central difference with
/// step `h`, |g_ad − g_fd| ≤ `tol`·max_j |g_fd| (per input). Returns the worst relative error seen.
fn grad_check(what: &str, inputs: &[Vec<f64>], f: &dyn Fn(Vec<Tensor<1>>) -> Tensor<1>, h: f64, tol: f64) -> f64 {
    let leaves: Vec<Tensor<1>> = inputs.iter().map(|v| t64(v, [v.len()]).require_grad()).collect();
    let grads = f(leaves.clone()).backward();
    let eval = |xs: &[Vec<f64>]| scalar(&f(xs.iter().map(|v| t64(v, [v.len()])).collect()));
    let mut worst = 0.0f64;
    for (i, (leaf, x)) in leaves.iter().zip(inputs).enumerate() {
        let ad = leaf.grad(&grads).map(|g| host(&g)).unwrap_or_else(|| vec![0.0; x.len()]);
        assert_eq!(ad.len(), x.len(), "{what}: gradient of input {i} has the wrong length");
        let fd: Vec<f64> = (0..x.len())
            .map(|j| {
                let mut xs = inputs.to_vec();
                xs[i][j] = x[j] + h;
                let up = eval(&xs);
                xs[i][j] = x[j] - h;
                (up - eval(&xs)) / (2.0 * h)
            })
            .collect();
        let scale = fd.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let (j, err) =
            ad.iter().zip(&fd).map(|(a, b)| (a - b).abs()).enumerate().fold(
                (0, 0.0),
                |m, (j, e)| {
                    if e > m.1 {
                        (j, e)
                    } else {
                        m
                    }
                },
            );
        assert!(scale > 0.0, "{what}: input {i} has an all-zero finite-difference gradient (a vacuous check)");
        let rel = err / scale;
        eprintln!("[grad] {what} input {i} ({} values): max |ad − fd| / max|fd| = {rel:.2e}", x.len());
        assert!(rel <= tol, "{what} input {i}[{j}]: autodiff {} vs finite difference {} (rel {rel:.2e})", ad[j], fd[j]);
        worst = worst.max(rel);
    }
    worst
}

/// Σ y ⊙ r for fixed random r: a scalar that every output element reaches with its own weight.
fn weighted_sum<const D: usize>(y: Tensor<D>, seed: u64) -> Tensor<1> {
    let dims = y.dims();
    let n: usize = dims.iter().product();
    let r = rand_vec(&mut CounterRng::new(seed, [77, n as u32, 0]), n, -1.0, 1.0);
    (y * t64(&r, [n]).reshape(dims)).sum()
}

// ---- ops -------------------------------------------------------------------------------------------------------

#[test]
fn conv_gradients_at_every_stride_and_padding_the_net_uses() {
    let seed = common::seed("conv_gradients_at_every_stride_and_padding_the_net_uses");
    // (batch, cin, side, cout, k, stride, pad, bias): stem 7×7/2 pad 3; block 3×3/1 and 3×3/2 pad 1; downsample
    // 1×1/2; decoder 3×3/1 and 1×1 with bias. Odd and even sides.
    let cases = [
        (2, 3, 9, 4, 7, 2, 3, false),
        (1, 3, 10, 2, 7, 2, 3, false),
        (2, 2, 6, 3, 3, 1, 1, false),
        (2, 2, 7, 3, 3, 2, 1, false),
        (1, 3, 5, 2, 1, 2, 0, false),
        (1, 4, 5, 3, 3, 1, 1, true),
        (2, 3, 4, 13, 1, 1, 0, true),
    ];
    for (c, &(n, cin, side, cout, k, s, p, bias)) in cases.iter().enumerate() {
        let mut rng = CounterRng::new(seed, [1, c as u32, 0]);
        let x = rand_vec(&mut rng, n * cin * side * side, -1.0, 1.0);
        let w = rand_vec(&mut rng, cout * cin * k * k, -0.5, 0.5);
        let b = rand_vec(&mut rng, cout, -0.5, 0.5);
        let f = move |t: Vec<Tensor<1>>| {
            let x = t[0].clone().reshape([n, cin, side, side]);
            let w = t[1].clone().reshape([cout, cin, k, k]);
            let b = bias.then(|| t[2].clone());
            let y = conv2d(x, w, b, ConvOptions::new([s, s], [p, p], [1, 1], 1));
            assert_eq!(y.dims()[2], (side + 2 * p - k) / s + 1, "conv output side");
            weighted_sum(y, seed ^ c as u64)
        };
        let inputs = if bias { vec![x, w, b] } else { vec![x, w] };
        grad_check(&format!("conv {k}×{k}/{s} pad {p} bias {bias}"), &inputs, &f, H_OPS, TOL_OPS);
    }
}

#[test]
fn relu_and_maxpool_gradients() {
    let seed = common::seed("relu_and_maxpool_gradients");
    let mut rng = CounterRng::new(seed, [2, 0, 0]);
    let x = away_from_zero(&mut rng, 2 * 3 * 4 * 4, 0.05);
    let f = |t: Vec<Tensor<1>>| weighted_sum(relu(t[0].clone().reshape([2, 3, 4, 4])), seed);
    grad_check("relu", &[x], &f, H_OPS, TOL_OPS);
    // ResNet's max-pool 3×3, stride 2, padding 1 (−∞), on odd and even sides; negative values make the padding
    // matter (a zero padding would win windows at the border).
    for (n, c, side) in [(2, 2, 7), (1, 3, 8)] {
        let x = distinct(&mut rng, n * c * side * side);
        let f = move |t: Vec<Tensor<1>>| {
            let x = t[0].clone().reshape([n, c, side, side]);
            let y = max_pool2d(x, MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]));
            assert_eq!(y.dims()[2], (side - 1) / 2 + 1, "pool output side");
            weighted_sum(y, seed ^ side as u64)
        };
        grad_check(&format!("max-pool 3×3/2 pad 1 on {side}²"), &[x], &f, H_OPS, TOL_OPS);
    }
}

#[test]
fn batchnorm_statistics_concat_and_upsample_gradients() {
    let seed = common::seed("batchnorm_statistics_concat_and_upsample_gradients");
    let mut rng = CounterRng::new(seed, [3, 0, 0]);
    let (n, c, s) = (2, 3, 3);
    let x = rand_vec(&mut rng, n * c * s * s, -1.0, 1.0);
    let g = rand_vec(&mut rng, c, 0.5, 1.5);
    let b = rand_vec(&mut rng, c, -0.5, 0.5);
    // PyTorch's train-mode BatchNorm: batch mean and biased variance over (N, H, W), ε = 1e-5.
    let f = |t: Vec<Tensor<1>>| {
        let x = t[0].clone().reshape([n, c, s, s]);
        let mean = x.clone().mean_dim(0).mean_dim(2).mean_dim(3);
        let var = (x.clone() - mean.clone()).square().mean_dim(0).mean_dim(2).mean_dim(3);
        let y =
            (x - mean) / (var + 1e-5).sqrt() * t[1].clone().reshape([1, c, 1, 1]) + t[2].clone().reshape([1, c, 1, 1]);
        weighted_sum(y, seed)
    };
    grad_check("batchnorm (batch statistics)", &[x.clone(), g.clone(), b.clone()], &f, H_OPS, TOL_OPS);
    // Eval mode: running statistics are constants; the gradient reaches x, γ and β.
    let (rm, rv) = (rand_vec(&mut rng, c, -0.3, 0.3), rand_vec(&mut rng, c, 0.5, 2.0));
    let f = |t: Vec<Tensor<1>>| {
        let x = t[0].clone().reshape([n, c, s, s]);
        let m = t64(&rm, [1, c, 1, 1]);
        let v = t64(&rv, [1, c, 1, 1]);
        let y = (x - m) / (v + 1e-5).sqrt() * t[1].clone().reshape([1, c, 1, 1]) + t[2].clone().reshape([1, c, 1, 1]);
        weighted_sum(y, seed ^ 1)
    };
    grad_check("batchnorm (running statistics)", &[x.clone(), g, b], &f, H_OPS, TOL_OPS);
    // Channel concat (the decoder's skip join).
    let y = rand_vec(&mut rng, n * 2 * s * s, -1.0, 1.0);
    let f = |t: Vec<Tensor<1>>| {
        let cat = Tensor::cat(vec![t[0].clone().reshape([n, c, s, s]), t[1].clone().reshape([n, 2, s, s])], 1);
        weighted_sum(cat, seed ^ 2)
    };
    grad_check("concat along channels", &[x.clone(), y], &f, H_OPS, TOL_OPS);
    // Bilinear ×2 with align_corners = false built from narrow / cat / stack / reshape (the primitives of the
    // net's upsample): out[2i] = ¼x[i−1] + ¾x[i], out[2i+1] = ¾x[i] + ¼x[i+1], edges replicated.
    let up = |x: Tensor<4>, dim: usize| {
        let m = x.dims()[dim];
        let p = Tensor::cat(vec![x.clone().narrow(dim, 0, 1), x.clone(), x.clone().narrow(dim, m - 1, 1)], dim);
        let even = p.clone().narrow(dim, 0, m) * 0.25 + p.clone().narrow(dim, 1, m) * 0.75;
        let odd = p.clone().narrow(dim, 1, m) * 0.75 + p.narrow(dim, 2, m) * 0.25;
        let mut shape = x.dims();
        shape[dim] *= 2;
        Tensor::stack::<5>(vec![even, odd], dim + 1).reshape(shape)
    };
    let f = |t: Vec<Tensor<1>>| weighted_sum(up(up(t[0].clone().reshape([n, c, s, s]), 2), 3), seed ^ 3);
    grad_check("bilinear ×2 from slices", &[x], &f, H_OPS, TOL_OPS);
}

#[test]
fn siren_sine_and_linear_layer_gradients() {
    let seed = common::seed("siren_sine_and_linear_layer_gradients");
    let mut rng = CounterRng::new(seed, [4, 0, 0]);
    let (n, fin, fout) = (5, 3, 4);
    let x = rand_vec(&mut rng, n * fin, -1.0, 1.0);
    // SIREN's first-layer scale (U(±1/3)) and ω₀ = 30.
    let w = rand_vec(&mut rng, fout * fin, -1.0 / 3.0, 1.0 / 3.0);
    let b = rand_vec(&mut rng, fout, -0.5, 0.5);
    let lin = |t: &[Tensor<1>]| {
        t[0].clone().reshape([n, fin]).matmul(t[1].clone().reshape([fout, fin]).transpose())
            + t[2].clone().reshape([1, fout])
    };
    let f = |t: Vec<Tensor<1>>| weighted_sum((lin(&t) * 30.0).sin(), seed);
    grad_check("SIREN sine layer sin(30·(x·Wᵀ + b))", &[x.clone(), w.clone(), b.clone()], &f, H_SIREN, TOL_OPS);
    let f = |t: Vec<Tensor<1>>| weighted_sum(lin(&t), seed ^ 1);
    grad_check("linear x·Wᵀ + b", &[x, w, b], &f, H_OPS, TOL_OPS);
}

// ---- loss ------------------------------------------------------------------------------------------------------

#[test]
fn mask_bce_gradient_including_the_cap() {
    let seed = common::seed("mask_bce_gradient_including_the_cap");
    let mut rng = CounterRng::new(seed, [5, 0, 0]);
    let (b, p) = (2, 12);
    let mut logits = rand_vec(&mut rng, b * p, -6.0, 6.0);
    let target: Vec<f64> = (0..b * p).map(|_| (rng.next_u32() & 1) as f64).collect();
    // The cap: a wrong pixel past ±100 costs exactly BCE_CAP and has no gradient; a right one costs ≈ 0.
    logits[0] = -150.0; // target forced 1 below: capped
    logits[1] = 130.0; // target 0: capped
    logits[2] = 99.5; // target 0: just under the cap, gradient 1/N
    logits[3] = -40.0; // target 0: ≈ 0 loss, gradient ≈ 0
    logits[4] = 0.0; // exactly 0 (where max(ℓ, 0) and |ℓ| have kinks): gradient (½ − m)/N
    let mut target = target;
    (target[0], target[1], target[2], target[3], target[4]) = (1.0, 0.0, 0.0, 0.0, 1.0);
    let tgt = target.clone();
    let f = move |t: Vec<Tensor<1>>| mask_bce(t[0].clone().reshape([b, p]), t64(&tgt, [b, p]));
    grad_check("mask BCE", &[logits.clone()], &f, H_OPS, TOL_OPS);
    let leaf = t64(&logits, [b * p]).require_grad();
    let grads = mask_bce(leaf.clone().reshape([b, p]), t64(&target, [b, p])).backward();
    let g = host(&leaf.grad(&grads).expect("gradient"));
    let n = (b * p) as f64;
    assert_eq!((g[0], g[1]), (0.0, 0.0), "capped pixels have no gradient");
    assert!((g[2] - 1.0 / n).abs() < 1e-15, "σ(99.5) − 0 = 1 to f64: {} vs {}", g[2], 1.0 / n);
    assert!(g[3].abs() < 1e-17, "σ(−40) ≈ 4e-18: {}", g[3]);
    // Elsewhere d/dℓ = (σ(ℓ) − m)/N.
    for i in 4..b * p {
        let want = (1.0 / (1.0 + (-logits[i]).exp()) - target[i]) / n;
        assert!((g[i] - want).abs() < 1e-15, "pixel {i}: {} vs {want}", g[i]);
    }
}

#[test]
fn info_nce_and_gathered_query_gradients() {
    let seed = common::seed("info_nce_and_gathered_query_gradients");
    let mut rng = CounterRng::new(seed, [6, 0, 0]);
    let (n, m) = (3, 4);
    let q = rand_vec(&mut rng, n * 12, -1.0, 1.0);
    let kp = rand_vec(&mut rng, n * 12, -1.0, 1.0);
    let kn = rand_vec(&mut rng, m * 12, -1.0, 1.0);
    let f = |t: Vec<Tensor<1>>| {
        info_nce(t[0].clone().reshape([n, 12]), t[1].clone().reshape([n, 12]), t[2].clone().reshape([m, 12]))
    };
    grad_check("InfoNCE", &[q, kp.clone(), kn.clone()], &f, H_OPS, TOL_OPS);
    // Large logits (|z| ~ 100): the max-shifted logsumexp keeps the gradient finite and exact.
    let big = |v: &[f64]| v.iter().map(|x| 3.0 * x).collect::<Vec<f64>>();
    let q = rand_vec(&mut rng, n * 12, -3.0, 3.0);
    grad_check("InfoNCE, large logits", &[q, big(&kp), big(&kn)], &f, H_OPS, TOL_OPS);
    // Through gather_queries: the gradient lands on the sampled pixels of channels 1..13 only (a pixel twice
    // gets both contributions).
    let (h, w) = (3, 4);
    let out = rand_vec(&mut rng, 13 * h * w, -1.0, 1.0);
    let pixels = [[0u32, 1], [2, 3], [0, 1]];
    let g = |t: Vec<Tensor<1>>| {
        let q = gather_queries(t[0].clone().reshape([13, h, w]), &pixels);
        info_nce(q, t64(&kp, [n, 12]), t64(&kn, [m, 12]))
    };
    grad_check("gather_queries → InfoNCE", std::slice::from_ref(&out), &g, H_OPS, TOL_OPS);
    let leaf = t64(&out, [13 * h * w]).require_grad();
    let grads = g(vec![leaf.clone()]).backward();
    let gr = host(&leaf.grad(&grads).expect("gradient"));
    for (i, v) in gr.iter().enumerate() {
        let (ch, px) = (i / (h * w), i % (h * w));
        let sampled = pixels.iter().any(|&[y, x]| (y * w as u32 + x) as usize == px);
        assert!(ch > 0 && sampled || *v == 0.0, "channel {ch} pixel {px} has gradient {v}");
    }
}

// ---- member ----------------------------------------------------------------------------------------------------

/// A member at w = 1/8, SIREN hidden `hidden`, 2 objects, its tensors cast to f64, with the BatchNorm
/// parameters and buffers and the (He-init zero) biases set to random values so that no layer is trivial.
fn f64_member(seed: u64, hidden: usize) -> BurnMember {
    let shape = NetShape::from_width(0.125, hidden).expect("shape");
    let w = init_member_with(seed, 0, 2, shape);
    let mut m = BurnMember::from_weights(&w, &dev()).expect("member");
    let mut rng = CounterRng::new(seed, [8, 0, 0]);
    for p in m.params_mut() {
        let v32: Vec<f32> = p.value.to_data().try_to_vec().expect("f32 parameters");
        let mut v: Vec<f64> = v32.iter().map(|&x| x as f64).collect();
        let bn_affine = p.shape.len() == 1
            && (p.key.contains(".bn") || p.key.contains("downsample.1") || p.key.starts_with("cnn.layer0.1"));
        for x in v.iter_mut() {
            let u = rng.next_f64();
            if p.key.ends_with("running_var") {
                *x = 0.5 + u;
            } else if p.key.ends_with("running_mean") {
                *x = 0.4 * u - 0.2;
            } else if bn_affine && p.key.ends_with("weight") {
                *x = 0.7 + 0.6 * u;
            } else if p.shape.len() == 1 {
                *x += 0.2 * u - 0.1;
            }
        }
        let n = v.len();
        p.value = t64(&v, [n]);
    }
    m.require_grad()
}

/// One batch of the training loss's inputs: crops, objects, mask targets, positives and their key points,
/// negative key points.
struct Batch {
    res: usize,
    x: Vec<f64>,
    objects: Vec<usize>,
    target: Vec<f64>,
    positives: Vec<Vec<[u32; 2]>>,
    pos_pts: Vec<Vec<f64>>,
    neg_pts: Vec<Vec<f64>>,
}

fn batch(seed: u64, objects: &[usize], res: usize, n_pos: usize, n_neg: usize) -> Batch {
    let mut rng = CounterRng::new(seed, [9, 0, 0]);
    let b = objects.len();
    let target: Vec<f64> = (0..b * res * res).map(|_| (rng.below(3) == 0) as u32 as f64).collect();
    let positives =
        (0..b).map(|_| (0..n_pos).map(|_| [rng.below(res as u32), rng.below(res as u32)]).collect()).collect();
    Batch {
        res,
        x: rand_vec(&mut rng, b * 3 * res * res, -2.0, 2.0),
        objects: objects.to_vec(),
        target,
        positives,
        pos_pts: (0..b).map(|_| rand_vec(&mut rng, n_pos * 3, -1.0, 1.0)).collect(),
        neg_pts: (0..b).map(|_| rand_vec(&mut rng, n_neg * 3, -1.0, 1.0)).collect(),
    }
}

/// The training loss of the trainer: mask BCE over all pixels + the mean over crops of InfoNCE.
fn member_loss(m: &mut BurnMember, x: Tensor<4>, bt: &Batch, mode: BnMode) -> Tensor<1> {
    let (b, r) = (bt.objects.len(), bt.res);
    let out = m.forward(x, &bt.objects, mode).expect("forward");
    assert_eq!(out.dims(), [b, 13, r, r]);
    let mut loss = mask_bce(out.clone().narrow(1, 0, 1).reshape([b, r * r]), t64(&bt.target, [b, r * r]));
    for i in 0..b {
        let o = bt.objects[i];
        let q = gather_queries(out.clone().narrow(0, i, 1).reshape([13, r, r]), &bt.positives[i]);
        let np = bt.pos_pts[i].len() / 3;
        let nn = bt.neg_pts[i].len() / 3;
        let kp = m.keys(o, t64(&bt.pos_pts[i], [np, 3])).expect("keys");
        let kn = m.keys(o, t64(&bt.neg_pts[i], [nn, 3])).expect("keys");
        loss = loss + info_nce(q, kp, kn) / b as f64;
    }
    loss
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Checks the autodiff gradient `g` of `f` at 0 along the unit direction ĝ and along a random unit direction:
/// |g·v − (f(h) − f(−h))/2h| ≤ `TOL_MEMBER`·‖g‖ + `FD_NOISE`·|f|, the second term the finite difference's
/// rounding floor. A finite difference that moves by more than a fifth of that between h and h/2 straddles a
/// kink (ReLU, max-pool switch): that direction is redrawn (at most 6 times). Returns the worst |Δ|/‖g‖.
fn directional_check(what: &str, g: &[f64], f: &dyn Fn(&[f64], f64) -> f64, rng: &mut CounterRng) -> f64 {
    let gn = norm(g);
    assert!(gn > 0.0 && gn.is_finite(), "{what}: gradient norm {gn}");
    let mut worst = 0.0f64;
    // (central difference, |f|) at step h.
    let fd = |v: &[f64], h: f64| {
        let (up, down) = (f(v, h), f(v, -h));
        ((up - down) / (2.0 * h), 0.5 * (up + down).abs())
    };
    for dir in 0..2 {
        let mut tries = 0;
        loop {
            let v: Vec<f64> = if dir == 0 && tries == 0 {
                g.iter().map(|x| x / gn).collect()
            } else {
                let r: Vec<f64> = g.iter().map(|_| rng.next_normal()).collect();
                let rn = norm(&r);
                r.iter().map(|x| x / rn).collect()
            };
            let ((d1, fabs), (d2, _)) = (fd(&v, H_MEMBER), fd(&v, H_MEMBER / 2.0));
            let allowed = TOL_MEMBER * gn + FD_NOISE * fabs;
            let ad = dot(g, &v);
            if (d1 - d2).abs() > 0.2 * allowed && tries < 6 {
                eprintln!("[grad] {what}: kink inside ±h ({d1} vs {d2} at h/2), redrawing the direction");
                tries += 1;
                continue;
            }
            let rel = (ad - d1).abs() / gn;
            eprintln!("[grad] {what} dir {dir}: g·v = {ad:.6e}, fd = {d1:.6e}, |Δ|/‖g‖ = {rel:.2e}");
            assert!(
                (ad - d1).abs() <= allowed,
                "{what}: g·v = {ad} vs finite difference {d1} (‖g‖ = {gn}, |f| = {fabs}, allowed {allowed:.2e})"
            );
            worst = worst.max(rel);
            break;
        }
    }
    worst
}

#[test]
fn key_net_gradients_every_parameter() {
    let seed = common::seed("key_net_gradients_every_parameter");
    let member = f64_member(seed, 8);
    let mut rng = CounterRng::new(seed, [10, 0, 0]);
    let n = 5;
    let pts = rand_vec(&mut rng, n * 3, -1.0, 1.0);
    let r = rand_vec(&mut rng, n * 12, -1.0, 1.0);
    let obj = 1;
    let idx: Vec<usize> =
        (0..member.params().len()).filter(|&i| member.params()[i].key.starts_with("mlps.1.")).collect();
    assert_eq!(idx.len(), 8, "four linear layers, weight and bias each");
    let host_params: Vec<Vec<f64>> = idx.iter().map(|&i| host(&member.params()[i].value)).collect();
    // f(params, points) = Σ keys ⊙ r.
    let f = |t: Vec<Tensor<1>>| {
        let mut m = member.clone();
        for (k, &i) in idx.iter().enumerate() {
            m.params_mut()[i].value = t[k].clone();
        }
        let keys = m.keys(obj, t[idx.len()].clone().reshape([n, 3])).expect("keys");
        (keys * t64(&r, [n, 12])).sum()
    };
    let mut inputs = host_params;
    inputs.push(pts);
    grad_check("SIREN key net (every parameter and the points)", &inputs, &f, H_SIREN, TOL_OPS);
}

/// The query-net check in one BatchNorm mode: directional derivatives of the training loss w.r.t. the input
/// and one tensor of each layer kind, on 3 crops of 32² through 2 objects' decoders.
fn query_net_check(mode: BnMode, tag: &str) {
    let seed = common::seed(tag);
    let base = f64_member(seed, 8);
    let bt = batch(seed, &[1, 0, 1], 32, 6, 5);
    let xs = [bt.objects.len(), 3, 32, 32];
    let loss_at = |m: &mut BurnMember, x: &[f64]| scalar(&member_loss(m, t64(x, xs), &bt, mode));
    let mut m = base.clone();
    let x = t64(&bt.x, xs).require_grad();
    let grads = member_loss(&mut m, x.clone(), &bt, mode).backward();
    let mut rng = CounterRng::new(seed, [11, 0, 0]);
    let mut worst = 0.0f64;
    // The input: every encoder layer (stem conv 7×7/2 pad 3, BN, ReLU, max-pool, both block kinds) and a
    // decoder per object.
    let gx = host(&x.grad(&grads).expect("input gradient"));
    let fx = |v: &[f64], e: f64| {
        let xe: Vec<f64> = bt.x.iter().zip(v).map(|(a, b)| a + e * b).collect();
        loss_at(&mut base.clone(), &xe)
    };
    worst = worst.max(directional_check(&format!("{tag}: input"), &gx, &fx, &mut rng));
    let keys = [
        "cnn.layer0.0.weight",                      // conv 7×7/2 pad 3
        "cnn.layer0.1.weight",                      // BN γ of the stem
        "cnn.layer0.1.bias",                        // BN β
        "cnn.layer1.1.0.conv1.weight",              // conv 3×3/1 after the max-pool
        "cnn.layer2.0.conv1.weight",                // conv 3×3/2
        "cnn.layer2.0.downsample.0.weight",         // conv 1×1/2
        "cnn.layer3.0.downsample.1.weight",         // BN of a downsample
        "cnn.layer4.1.bn2.bias",                    // deepest BN
        "cnn.decoder0_layer4_1x1.0.weight",         // skip 1×1 + ReLU
        "cnn.decoder1_layer0_1x1.0.bias",           // shallowest skip
        "cnn.decoder1_conv_up3.0.weight",           // upsample + concat + conv 3×3
        "cnn.decoder0_conv_up0.0.weight",           // upsample + concat + conv 3×3
        "cnn.decoder1_conv_original_size.0.weight", // upsample to full size + conv
        "cnn.decoder0_conv_last.weight",            // the 13-channel head
        "cnn.decoder1_conv_last.bias",
        "mlps.0.net.0.linear.weight", // key net, through InfoNCE
        "mlps.1.net.1.linear.bias",   // hidden sine layer
        "mlps.1.net.3.weight",        // the key net's last linear layer
    ];
    for key in keys {
        let i = base.params().iter().position(|p| p.key == key).unwrap_or_else(|| panic!("no parameter {key}"));
        assert_ne!(base.params()[i].group, ParamGroup::Buffer, "{key}");
        let g = host(&m.params()[i].value.grad(&grads).unwrap_or_else(|| panic!("{key} has no gradient")));
        let theta = host(&base.params()[i].value);
        let f = |v: &[f64], e: f64| {
            let mut mm = base.clone();
            let te: Vec<f64> = theta.iter().zip(v).map(|(a, b)| a + e * b).collect();
            mm.params_mut()[i].value = t64(&te, [te.len()]);
            loss_at(&mut mm, &bt.x)
        };
        worst = worst.max(directional_check(&format!("{tag}: {key}"), &g, &f, &mut rng));
    }
    // InfoNCE is invariant to one vector added to every key of a crop (each logit of a pixel moves by the same
    // q·c), so the key nets' last bias has no gradient.
    for o in 0..2 {
        let key = format!("mlps.{o}.net.3.bias");
        let i = base.params().iter().position(|p| p.key == key).expect("last bias");
        let g = host(&m.params()[i].value.grad(&grads).expect("last-bias gradient"));
        assert!(norm(&g) < 1e-12, "{key}: gradient {g:?}, not 0");
    }
    eprintln!("[grad] {tag}: worst |Δ|/‖g‖ = {worst:.2e} (tolerance {TOL_MEMBER:e}, h = {H_MEMBER:e})");
}

#[test]
fn query_net_gradients_batchnorm_eval() {
    query_net_check(BnMode::Eval, "query_net_gradients_batchnorm_eval");
}

#[test]
fn query_net_gradients_batchnorm_train() {
    query_net_check(BnMode::Train { momentum: 0.1 }, "query_net_gradients_batchnorm_train");
}

#[test]
fn batchnorm_train_mode_moves_the_running_statistics_and_absent_objects_get_no_gradient() {
    let seed = common::seed("batchnorm_train_mode_moves_the_running_statistics");
    let mut m = f64_member(seed, 8);
    let bt = batch(seed, &[0, 0], 32, 4, 4);
    let find = |m: &BurnMember, k: &str| m.params().iter().position(|p| p.key == k).expect("key");
    let (iw, im, iv) =
        (find(&m, "cnn.layer0.0.weight"), find(&m, "cnn.layer0.1.running_mean"), find(&m, "cnn.layer0.1.running_var"));
    let (mean0, var0) = (host(&m.params()[im].value), host(&m.params()[iv].value));
    let c = mean0.len();
    // The stem's pre-BN activation, from burn's conv directly: its batch mean and unbiased variance.
    let x = t64(&bt.x, [2, 3, 32, 32]);
    let w = m.params()[iw].value.clone().reshape([c, 3, 7, 7]);
    let y = host(&conv2d(x.clone(), w, None, ConvOptions::new([2, 2], [3, 3], [1, 1], 1)));
    let per = y.len() / (2 * c);
    let grads = member_loss(&mut m, x, &bt, BnMode::Train { momentum: 0.1 }).backward();
    let (mean1, var1) = (host(&m.params()[im].value), host(&m.params()[iv].value));
    for ch in 0..c {
        let vals: Vec<f64> = (0..2).flat_map(|b| y[(b * c + ch) * per..(b * c + ch + 1) * per].to_vec()).collect();
        let mu = vals.iter().sum::<f64>() / vals.len() as f64;
        let unbiased = vals.iter().map(|v| (v - mu).powi(2)).sum::<f64>() / (vals.len() - 1) as f64;
        assert!((mean1[ch] - (0.9 * mean0[ch] + 0.1 * mu)).abs() < 1e-12, "running_mean[{ch}]");
        assert!((var1[ch] - (0.9 * var0[ch] + 0.1 * unbiased)).abs() < 1e-12, "running_var[{ch}]");
    }
    // Eval mode leaves them alone.
    let _ = member_loss(&mut m, t64(&bt.x, [2, 3, 32, 32]), &bt, BnMode::Eval);
    assert_eq!(host(&m.params()[im].value), mean1);
    // Object 1 is absent from the batch: its decoder and key net get no gradient (None or zeros).
    for p in m.params().iter().filter(|p| p.key.starts_with("cnn.decoder1_") || p.key.starts_with("mlps.1.")) {
        if let Some(g) = p.value.grad(&grads) {
            assert!(host(&g).iter().all(|v| *v == 0.0), "{} has a gradient", p.key);
        }
    }
}
