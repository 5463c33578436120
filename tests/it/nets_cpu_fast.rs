//! The CPU backend's fast inference forward (BatchNorm folded into the convolutions, fused bias and ReLU, one-op
//! bilinear ×2) against the unfolded eval-mode forward that training validates with, plus the ignored timing
//! tools behind the issue-13 goal: a per-op profile of the 224² w = 1 query net and an alternating A/B of the
//! two forwards in one process.

use burn::tensor::activation::relu;
use burn::tensor::module::{conv2d, interpolate, max_pool2d};
use burn::tensor::ops::{ConvOptions, InterpolateMode, InterpolateOptions, MaxPoolOptions};
use burn::tensor::{Device, Tensor, TensorData};
use posemble::nets::burn_net::{BnMode, BurnMember, FoldedMember};
use posemble::nets::cpu::rel_l2;
use posemble::nets::cpu_backend::CpuEnsemble;
use posemble::nets::init::init_member_with;
use posemble::nets::weights::{MemberWeights, NetShape};
use posemble::nets::Crop;
use posemble::rng::CounterRng;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

fn uniform(rng: &mut CounterRng, lo: f64, hi: f64) -> f32 {
    (lo + (hi - lo) * rng.next_f64()) as f32
}

/// A He-init member with every BatchNorm moved off (γ, β, μ, var) = (1, 0, 0, 1): γ ∈ [0.5, 1.5], β, μ ∈ ±0.3,
/// var ∈ [0.3, 3], so that a fold that drops or misplaces any of the four shows.
fn bn_member(seed: u64, w: f64, n_objects: usize) -> MemberWeights {
    let m = init_member_with(seed, 0, n_objects, NetShape::from_width(w, 64).expect("shape"));
    let mut sd = m.to_state_dict();
    let bn_prefixes: Vec<String> =
        sd.keys().filter_map(|k| k.strip_suffix(".running_var").map(str::to_string)).collect();
    assert!(bn_prefixes.len() >= 20, "ResNet18 has 20 BatchNorms, found {}", bn_prefixes.len());
    let mut rng = CounterRng::new(seed ^ 0xf01d, [0, 0, 0]);
    for p in &bn_prefixes {
        let mut edit = |suffix: &str, lo: f64, hi: f64| {
            let t = sd.get_mut(&format!("{p}.{suffix}")).expect("BatchNorm tensor");
            t.data.iter_mut().for_each(|v| *v = uniform(&mut rng, lo, hi));
        };
        edit("weight", 0.5, 1.5);
        edit("bias", -0.3, 0.3);
        edit("running_mean", -0.3, 0.3);
        edit("running_var", 0.3, 3.0);
    }
    MemberWeights::from_state_dict(&sd, Path::new("bn-perturbed")).expect("state dict")
}

fn input(seed: u32, b: usize, res: usize, dev: &Device) -> Tensor<4> {
    let mut rng = CounterRng::new(0x1a_9e, [seed, 0, 0]);
    let n = b * 3 * res * res;
    let v: Vec<f32> = (0..n).map(|_| rng.next_f32() * 4.0 - 2.0).collect();
    Tensor::<1>::from_data(TensorData::new(v, [n]), dev).reshape([b, 3, res, res])
}

fn host(t: Tensor<4>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().expect("f32 tensor")
}

/// The folded forward against the unfolded eval forward (BatchNorm as four elementwise ops, bilinear from slices)
/// on the same member: w = 1 at 32² and w = ¼ at 64², three crops of two objects in mixed order, so the
/// per-object grouping is exercised too. Both run in f32; folding in f64 and the reordered bilinear sums move the
/// result by rounding only (≈ 1e-7 relative), far inside 1e-5.
#[test]
fn folded_forward_equals_the_eval_forward() {
    let dev = Device::flex();
    for (w, res) in [(1.0, 32), (0.25, 64)] {
        let mw = bn_member(11, w, 2);
        let mut m = BurnMember::from_weights(&mw, &dev).expect("member");
        let f = FoldedMember::new(&m).expect("fold");
        assert_eq!(f.n_objects(), 2);
        let x = input(1, 3, res, &dev);
        let objects = [1, 0, 1];
        let want: Vec<f64> =
            host(m.forward(x.clone(), &objects, BnMode::Eval).expect("eval")).iter().map(|&v| v as f64).collect();
        let got = host(f.forward(x.clone(), &objects).expect("folded"));
        assert_eq!(got.len(), 3 * 13 * res * res);
        let e = rel_l2(&got, &want);
        println!("w = {w}, {res}²: folded vs eval rel L2 {e:.2e}");
        assert!(e <= 1e-5, "w = {w}: folded vs eval rel L2 {e:e}");
        // Each crop on its own gives the same rows (no cross-crop mixing in grouping or BatchNorm).
        let one = host(f.forward(x.clone().narrow(0, 1, 1), &[0]).expect("one crop"));
        let p = 13 * res * res;
        assert!(rel_l2(&one, &want[p..2 * p]) <= 1e-5);
        // The check can fail: folding a member whose running variance differs gives a different net.
        let mut sd = mw.to_state_dict();
        sd.get_mut("cnn.layer0.1.running_var").expect("bn1 var").data.iter_mut().for_each(|v| *v *= 2.0);
        let other = MemberWeights::from_state_dict(&sd, Path::new("var×2")).expect("state dict");
        let g = FoldedMember::new(&BurnMember::from_weights(&other, &dev).expect("member")).expect("fold");
        let e2 = rel_l2(&host(g.forward(x, &objects).expect("folded")), &want);
        assert!(e2 > 1e-3, "a changed running variance moved the output by only {e2:e}");
    }
}

/// burn's one-op bilinear ×2 (what the folded forward upsamples with) against PyTorch's align_corners = false
/// formula in f64 on a 3×4 map: source coordinate (o + ½)/2 − ½, clamped at 0, the far neighbour clamped to the
/// edge.
#[test]
fn interpolate_is_pytorch_bilinear_align_corners_false() {
    let dev = Device::flex();
    let (h, w) = (3usize, 4usize);
    let vals: Vec<f32> = (0..2 * h * w).map(|i| ((i * 7) % 11) as f32 - 5.0).collect();
    let x = Tensor::<1>::from_data(TensorData::new(vals.clone(), [2 * h * w]), &dev).reshape([1, 2, h, w]);
    let opts = InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size([2 * h, 2 * w]);
    let got = host(interpolate(x, opts.with_align_corners(false)));
    let src = |o: usize, n: usize| {
        let s = ((o as f64 + 0.5) / 2.0 - 0.5).max(0.0);
        let i0 = s.floor() as usize;
        (i0, (i0 + 1).min(n - 1), s - i0 as f64)
    };
    let mut want = Vec::new();
    for c in 0..2 {
        for oy in 0..2 * h {
            let (y0, y1, fy) = src(oy, h);
            for ox in 0..2 * w {
                let (x0, x1, fx) = src(ox, w);
                let v = |y: usize, x: usize| vals[c * h * w + y * w + x] as f64;
                want.push(
                    (1.0 - fy) * ((1.0 - fx) * v(y0, x0) + fx * v(y0, x1))
                        + fy * ((1.0 - fx) * v(y1, x0) + fx * v(y1, x1)),
                );
            }
        }
    }
    // Hand values at the corner and one interior point: out[0][0] = x[0][0]; out[1][1] = (¾·¾)x00 + (¾·¼)(x01 +
    // x10) + (¼·¼)x11.
    assert_eq!(want[0], vals[0] as f64);
    let hand = 0.5625 * vals[0] as f64 + 0.1875 * (vals[1] + vals[w]) as f64 + 0.0625 * vals[w + 1] as f64;
    assert!((want[2 * w + 1] - hand).abs() < 1e-12);
    assert!(rel_l2(&got, &want) < 1e-7, "{}", rel_l2(&got, &want));
}

/// Old (eval forward: BatchNorm as four ops, slice-built bilinear) against new (folded) forward of one 224² crop
/// at w = 1, alternating in one process, three runs each. Run: `cargo test --release --test it
/// nets_cpu_fast::ab -- --ignored --nocapture`.
#[test]
#[ignore]
fn ab_forward_224_w1() {
    let dev = Device::flex();
    let mw = bn_member(3, 1.0, 1);
    let mut m = BurnMember::from_weights(&mw, &dev).expect("member");
    let f = FoldedMember::new(&m).expect("fold");
    let x = input(2, 1, 224, &dev);
    let (mut old, mut new) = (Vec::new(), Vec::new());
    let _ = host(f.forward(x.clone(), &[0]).expect("warm-up"));
    for _ in 0..5 {
        let t = Instant::now();
        let a = host(m.forward(x.clone(), &[0], BnMode::Eval).expect("eval"));
        old.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let b = host(f.forward(x.clone(), &[0]).expect("folded"));
        new.push(t.elapsed().as_secs_f64());
        let e = rel_l2(&b, &a.iter().map(|&v| v as f64).collect::<Vec<_>>());
        assert!(e <= 1e-5, "{e:e}");
    }
    let best = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    println!("old eval forward s: {old:.3?}\nnew folded forward s: {new:.3?}");
    println!("best old / best new = {:.3}; mean ratio = {:.3}", best(&old) / best(&new), {
        old.iter().sum::<f64>() / new.iter().sum::<f64>()
    });
}

fn rand_t4(rng: &mut CounterRng, dims: [usize; 4], dev: &Device) -> Tensor<4> {
    let n: usize = dims.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.next_f32() * 2.0 - 1.0).collect();
    Tensor::<1>::from_data(TensorData::new(v, [n]), dev).reshape(dims)
}

fn rand_t1(rng: &mut CounterRng, n: usize, dev: &Device) -> Tensor<1> {
    let v: Vec<f32> = (0..n).map(|_| rng.next_f32() + 0.5).collect();
    Tensor::<1>::from_data(TensorData::new(v, [n]), dev)
}

/// Per-op timer: best of `reps` of each labelled op, summed by kind.
struct Prof {
    reps: usize,
    rows: Vec<(String, String, f64, f64)>,
}

impl Prof {
    fn time<T>(&mut self, kind: &str, label: &str, flops: f64, mut f: impl FnMut() -> T) -> T {
        let mut out = f();
        let mut best = f64::INFINITY;
        for _ in 0..self.reps {
            let t = Instant::now();
            out = f();
            best = best.min(t.elapsed().as_secs_f64());
        }
        self.rows.push((kind.to_string(), label.to_string(), best, flops));
        out
    }
}

fn sync(t: &Tensor<4>) {
    // burn-flex is eager; reading one value makes sure.
    let _ = t.clone().narrow(0, 0, 1).narrow(1, 0, 1).narrow(2, 0, 1).narrow(3, 0, 1).into_data();
}

fn conv_flops(x: &Tensor<4>, w: &Tensor<4>, stride: usize) -> f64 {
    let [_, _, h, _] = x.dims();
    let [co, ci, k, _] = w.dims();
    let s = (h + 2 * (k / 2) - k) / stride + 1;
    2.0 * (s * s * co * ci * k * k) as f64
}

/// Per-op profile of one 224² crop through a w = 1 query net (encoder + one decoder), op by op with burn-flex,
/// shapes as burn_net.rs runs them. Run: `cargo test --release --test it nets_cpu_fast::profile -- --ignored
/// --nocapture` (or without --release: burn's kernels are built at opt-level 2 either way).
#[test]
#[ignore]
fn profile_224_w1() {
    let dev = Device::flex();
    let mut rng = CounterRng::new(7, [0, 0, 0]);
    let mut p = Prof { reps: 3, rows: Vec::new() };
    let mut rng2 = CounterRng::new(8, [0, 0, 0]);
    let res = 224;
    let opts = |s: usize, pad: usize| ConvOptions::new([s; 2], [pad; 2], [1, 1], 1);
    let mut conv = |p: &mut Prof, label: &str, x: &Tensor<4>, co: usize, k: usize, s: usize, bias: bool| {
        let ci = x.dims()[1];
        let w = rand_t4(&mut rng, [co, ci, k, k], &dev) * 0.05;
        let b = bias.then(|| rand_t1(&mut rng, co, &dev));
        let f = conv_flops(x, &w, s);
        let y = p.time("conv", label, f, || {
            let y = conv2d(x.clone(), w.clone(), b.clone(), opts(s, k / 2));
            sync(&y);
            y
        });
        // The same product as one GEMM ([co, ci·k²] · [ci·k², H·W]): what the convolution's FLOPs cost at the
        // library's matmul rate on this shape.
        let [_, _, ho, wo] = y.dims();
        let a = rand_t4(&mut rng, [1, 1, co, ci * k * k], &dev);
        let bm = rand_t4(&mut rng, [1, 1, ci * k * k, ho * wo], &dev);
        p.time("gemm-equivalent", label, f, || {
            let y = a.clone().matmul(bm.clone());
            sync(&y);
            y
        });
        y
    };
    let bn = |p: &mut Prof, label: &str, x: &Tensor<4>| {
        let c = x.dims()[1];
        let mut r = CounterRng::new(9, [c as u32, 0, 0]);
        let (m, v, g, b) = (
            rand_t1(&mut r, c, &dev).reshape([1, c, 1, 1]),
            rand_t1(&mut r, c, &dev).reshape([1, c, 1, 1]),
            rand_t1(&mut r, c, &dev).reshape([1, c, 1, 1]),
            rand_t1(&mut r, c, &dev).reshape([1, c, 1, 1]),
        );
        p.time("bn (4 ops)", label, 0.0, || {
            let y = (x.clone() - m.clone()) / (v.clone() + 1e-5).sqrt() * g.clone() + b.clone();
            sync(&y);
            y
        })
    };
    let rl = |p: &mut Prof, label: &str, x: &Tensor<4>| {
        p.time("relu", label, 0.0, || {
            let y = relu(x.clone());
            sync(&y);
            y
        })
    };
    let x = rand_t4(&mut CounterRng::new(1, [0, 0, 0]), [1, 3, res, res], &dev);
    let y = conv(&mut p, "conv1 7x7/2 3->64", &x, 64, 7, 2, false);
    let y = bn(&mut p, "bn1", &y);
    let l0 = rl(&mut p, "relu1", &y);
    let mut cur = p.time("maxpool", "maxpool", 0.0, || {
        let y = max_pool2d(l0.clone(), MaxPoolOptions::new([3, 3]).with_stride([2, 2]).with_padding([1, 1]));
        sync(&y);
        y
    });
    let mut skips = vec![l0.clone()];
    let mut cin = 64;
    for (l, c) in [64usize, 128, 256, 512].into_iter().enumerate() {
        for blk in 0..2 {
            let s = if l > 0 && blk == 0 { 2 } else { 1 };
            let t = conv(&mut p, &format!("layer{} b{blk} conv1 {cin}->{c}", l + 1), &cur, c, 3, s, false);
            let t = bn(&mut p, "enc bn", &t);
            let t = rl(&mut p, "enc relu", &t);
            let t = conv(&mut p, &format!("layer{} b{blk} conv2 {c}->{c}", l + 1), &t, c, 3, 1, false);
            let t = bn(&mut p, "enc bn", &t);
            let idn = if cin != c {
                let d = conv(&mut p, &format!("layer{} down 1x1/2", l + 1), &cur, c, 1, 2, false);
                bn(&mut p, "enc bn", &d)
            } else {
                cur.clone()
            };
            let sum = p.time("add", "residual add", 0.0, || {
                let y = t.clone() + idn.clone();
                sync(&y);
                y
            });
            cur = rl(&mut p, "enc relu", &sum);
            cin = c;
        }
        skips.push(cur.clone());
    }
    // Decoder.
    let sk = |p: &mut Prof, l: usize, conv: &mut dyn FnMut(&mut Prof, &str, &Tensor<4>) -> Tensor<4>| {
        let y = conv(p, &format!("skip{l} 1x1"), &skips[l]);
        rl(p, "dec relu", &y)
    };
    let mut conv_same = |p: &mut Prof, label: &str, x: &Tensor<4>| {
        let c = x.dims()[1];
        conv(p, label, x, c, 1, 1, true)
    };
    let mut x = sk(&mut p, 4, &mut conv_same);
    let ups = [(3usize, 512usize), (2, 256), (1, 256), (0, 128)];
    let mut skip_outs = Vec::new();
    for &(l, _) in &ups {
        skip_outs.push(sk(&mut p, l, &mut conv_same));
    }
    let slices_up = |p: &mut Prof, label: &str, x: &Tensor<4>| {
        p.time("upsample (slices)", label, 0.0, || {
            let y = upsample_slices(x.clone());
            sync(&y);
            y
        })
    };
    let interp_up = |p: &mut Prof, label: &str, x: &Tensor<4>| {
        let [_, _, h, w] = x.dims();
        p.time("upsample (interpolate)", label, 0.0, || {
            let y = interpolate(
                x.clone(),
                InterpolateOptions::new(InterpolateMode::Bilinear)
                    .with_output_size([2 * h, 2 * w])
                    .with_align_corners(false),
            );
            sync(&y);
            y
        })
    };
    let mut decoder_convs = Vec::new();
    for (i, &(_, co)) in ups.iter().enumerate() {
        let label = format!("up to {}", x.dims()[2] * 2);
        let u = slices_up(&mut p, &label, &x);
        let u2 = interp_up(&mut p, &label, &x);
        let d = (u.clone() - u2).abs().max().into_data().try_to_vec::<f32>().expect("f32")[0];
        let cat = p.time("cat", &label, 0.0, || {
            let y = Tensor::cat(vec![u.clone(), skip_outs[i].clone()], 1);
            sync(&y);
            y
        });
        let y = conv(
            &mut p,
            &format!("conv_up{} {}->{co} at {}", 3 - i, cat.dims()[1], cat.dims()[2]),
            &cat,
            co,
            3,
            1,
            true,
        );
        x = rl(&mut p, "dec relu", &y);
        decoder_convs.push(d);
    }
    let u = slices_up(&mut p, "up to 224", &x);
    let _ = interp_up(&mut p, "up to 224", &x);
    let y = conv(&mut p, "original_size 128->64 at 224", &u, 64, 3, 1, true);
    let y = rl(&mut p, "dec relu", &y);
    let _ = conv(&mut p, "conv_last 64->13", &y, 13, 1, 1, true);
    println!("max |slices − interpolate| per upsample: {decoder_convs:?}");
    let mut by_kind: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    println!("{:<24} {:<40} {:>9} {:>8}", "kind", "op", "ms", "GFLOP/s");
    for (k, l, s, f) in &p.rows {
        let g = if *f > 0.0 { format!("{:.1}", f / s / 1e9) } else { String::new() };
        println!("{k:<24} {l:<40} {:>9.2} {g:>8}", s * 1e3);
        let e = by_kind.entry(k.clone()).or_default();
        e.0 += s;
        e.1 += 1;
    }
    let flops: f64 = p.rows.iter().map(|r| r.3).sum();
    let flops = flops / 2.0;
    let conv_s = by_kind.get("conv").map_or(0.0, |e| e.0);
    let gemm_s = by_kind.get("gemm-equivalent").map_or(0.0, |e| e.0);
    println!("same GEMMs as matmul: {:.3} s = {:.1} GFLOP/s", gemm_s, flops / gemm_s / 1e9);
    let a = rand_t4(&mut rng2, [1, 1, 1024, 1024], &dev);
    let mut best = f64::INFINITY;
    for _ in 0..4 {
        let t = Instant::now();
        sync(&a.clone().matmul(a.clone()));
        best = best.min(t.elapsed().as_secs_f64());
    }
    println!("sgemm 1024³: {:.1} GFLOP/s", 2.0 * 1024f64.powi(3) / best / 1e9);
    println!("convs: {:.1} GFLOP in {:.3} s = {:.1} GFLOP/s", flops / 1e9, conv_s, flops / conv_s / 1e9);
    for (k, (s, n)) in &by_kind {
        println!("{k:<24} {n:>3} ops {:>9.2} ms", s * 1e3);
    }
}

/// Bilinear ×2 as burn_net/layers.rs builds it from slices (the training path).
fn upsample_slices(x: Tensor<4>) -> Tensor<4> {
    fn dim1(x: Tensor<4>, dim: usize) -> Tensor<4> {
        let n = x.dims()[dim];
        let padded = Tensor::cat(vec![x.clone().narrow(dim, 0, 1), x.clone(), x.clone().narrow(dim, n - 1, 1)], dim);
        let prev = padded.clone().narrow(dim, 0, n);
        let mid = padded.clone().narrow(dim, 1, n);
        let next = padded.narrow(dim, 2, n);
        let even = prev * 0.25 + mid.clone() * 0.75;
        let odd = mid * 0.75 + next * 0.25;
        let mut shape = x.dims();
        shape[dim] *= 2;
        Tensor::stack::<5>(vec![even, odd], dim + 1).reshape(shape)
    }
    dim1(dim1(x, 2), 3)
}

/// Running members at once changes nothing: three members (w = ⅛, 64²) on two crops of different objects give
/// bit-identical outputs with one, two and three member threads, in member order (each member differs).
#[test]
fn member_threads_do_not_change_outputs() {
    let ws: Vec<MemberWeights> = (0..3).map(|s| bn_member(20 + s, 0.125, 2)).collect();
    let dev = Device::flex();
    let x0 = host(input(5, 1, 64, &dev));
    let x1 = host(input(6, 1, 64, &dev));
    let crops = [Crop { object: 1, input: &x0 }, Crop { object: 0, input: &x1 }];
    let flat = |t: usize| -> Vec<Vec<Vec<f32>>> {
        let e = CpuEnsemble::new(&ws).expect("ensemble").with_member_threads(t);
        e.forward(&crops)
            .expect("forward")
            .into_iter()
            .map(|m| m.into_iter().map(|o| o.mask_logits.into_iter().chain(o.query).collect()).collect())
            .collect()
    };
    let one = flat(1);
    assert_eq!(one.len(), 3);
    assert!(one[0][0] != one[1][0] && one[1][0] != one[2][0], "members must differ");
    assert!(flat(2) == one && flat(3) == one);
}

/// The CPU backend's ensemble forward of one 224² crop at w = 1, four members, one member at a time against two
/// at once, alternating, three runs each. Run with `--ignored --nocapture`.
#[test]
#[ignore]
fn ab_member_threads_224_w1() {
    let ws: Vec<MemberWeights> = (0..4).map(|s| bn_member(30 + s, 1.0, 1)).collect();
    let x = host(input(7, 1, 224, &Device::flex()));
    let crops = [Crop { object: 0, input: &x }];
    let seq = CpuEnsemble::new(&ws).expect("ensemble").with_member_threads(1);
    let par = CpuEnsemble::new(&ws).expect("ensemble").with_member_threads(2);
    par.forward(&crops).expect("warm-up");
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for _ in 0..3 {
        let t = Instant::now();
        seq.forward(&crops).expect("seq");
        a.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        par.forward(&crops).expect("par");
        b.push(t.elapsed().as_secs_f64());
    }
    let best = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    println!("4 members, 1 at a time s: {a:.3?}\n4 members, 2 at a time s: {b:.3?}");
    println!(
        "best ratio seq/par = {:.3}; sum ratio = {:.3}",
        best(&a) / best(&b),
        a.iter().sum::<f64>() / b.iter().sum::<f64>()
    );
}
