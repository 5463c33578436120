//! The nets: every GPU layer against the f64 reference (seeded inputs above one workgroup, outputs poisoned with
//! NaN first, relative L2 ≤ 1e-4), the whole nets against the reference and against PyTorch itself
//! (tests/data/nets, written by make_reference.py with torch), the checkpoint/safetensors loaders and their errors,
//! and the paper's initialisation.

use crate::{common, gpu_shared::ctx};
use posemble::gpu::GpuBuffer;
use posemble::io::npy::read_npy_f32;
use posemble::nets::conv::{record_conv, Activation, ConvCall, ConvKernel, GpuConv, OutLayout};
use posemble::nets::cpu::{self, rel_l2, Act};
use posemble::nets::resample::{record_resample, Resample, ResampleCall};
use posemble::nets::weights::{self, Conv, MemberWeights, StateDict, Tensor};
use posemble::nets::{init, rotate, torch_ckpt, Crop, Ensemble};
use posemble::rng::{mix32, CounterRng};
use posemble::Error;

const TOL: f64 = 1e-4;

// ---- the formula make_reference.py uses (bit-exact: integer hash, f64 arithmetic, one rounding to f32) ----------

fn fnv1a(s: &str) -> u32 {
    s.bytes().fold(0x811c_9dc5u32, |h, b| (h ^ b as u32).wrapping_mul(0x0100_0193))
}

fn formula_uniform(key: &str, n: usize) -> Vec<f64> {
    let s = fnv1a(key);
    (0..n as u32).map(|i| mix32(s ^ mix32(i)) as f64 / 2f64.powi(31) - 1.0).collect()
}

fn formula_tensor(key: &str, shape: &[usize]) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let u = formula_uniform(key, n);
    let first = key.contains(".net.0.");
    let f = |u: f64| -> f64 {
        if key.ends_with("running_mean") {
            0.1 * u
        } else if key.ends_with("running_var") {
            1.0 + 0.25 * (u + 1.0)
        } else if key.starts_with("mlps.") {
            let b = match (key.ends_with("weight"), first) {
                (true, true) => 1.0 / 3.0,
                (true, false) => (6.0f64 / 256.0).sqrt() / 30.0,
                (false, true) => 1.0 / 3f64.sqrt(),
                (false, false) => 1.0 / 16.0,
            };
            u * b
        } else if shape.len() == 4 {
            u * (6.0 / shape[1..].iter().product::<usize>() as f64).sqrt()
        } else if key.ends_with("weight") {
            1.0 + 0.2 * u
        } else {
            0.1 * u
        }
    };
    u.into_iter().map(|x| f(x) as f32).collect()
}

/// SurfEmb's state dict (2 objects) with formula values: keys and shapes from our writer.
fn formula_state_dict() -> StateDict {
    static SD: std::sync::OnceLock<StateDict> = std::sync::OnceLock::new();
    SD.get_or_init(|| {
        let mut sd = init::init_member(0, 0, 2).to_state_dict();
        for (k, t) in sd.iter_mut() {
            t.data = formula_tensor(k, &t.shape);
        }
        sd
    })
    .clone()
}

fn formula_member() -> MemberWeights {
    MemberWeights::from_state_dict(&formula_state_dict(), std::path::Path::new("formula")).expect("member")
}

/// PyTorch's (13, H, W) → our mask plane ++ H×W×12 queries.
fn torch_to_head(chw: &[f32], p: usize) -> Vec<f64> {
    let mut v: Vec<f64> = chw[..p].iter().map(|&x| x as f64).collect();
    for px in 0..p {
        for j in 0..12 {
            v.push(chw[(1 + j) * p + px] as f64);
        }
    }
    v
}

fn act_to_head(a: &Act) -> Vec<f64> {
    let p = a.h * a.w;
    let mut v: Vec<f64> = a.data[..p].to_vec();
    for px in 0..p {
        for j in 0..12 {
            v.push(a.data[(1 + j) * p + px]);
        }
    }
    v
}

fn head_of(o: &posemble::nets::CropOutput) -> Vec<f32> {
    let mut v = o.mask_logits.clone();
    v.extend_from_slice(&o.query);
    v
}

// ---- PyTorch compatibility ----------------------------------------------------------------------------------------

#[test]
fn pytorch_reference_full_net_and_keys() {
    let ctx = ctx();
    let member = formula_member();
    let (_, x0) = read_npy_f32(common::data("nets/input0.npy")).expect("input0");
    let (_, x1) = read_npy_f32(common::data("nets/input1.npy")).expect("input1");
    // The formula reproduces the inputs bit for bit (a check of the formula itself).
    assert_eq!(x0, formula_tensor("input0", &[3, 64, 64]).iter().map(|v| v * 2.0).collect::<Vec<_>>());
    let ens = Ensemble::new(ctx, std::slice::from_ref(&member)).expect("upload");
    let out = ens.forward(ctx, &[Crop { object: 1, input: &x1 }, Crop { object: 0, input: &x0 }]).expect("fwd");
    let out = out.read(ctx).expect("read");
    let p = 64 * 64;
    for (crop, (obj, x)) in [(1usize, &x1), (0, &x0)].into_iter().enumerate() {
        let (shape, t) = read_npy_f32(common::data(&format!("nets/out{obj}.npy"))).expect("out");
        assert_eq!(shape, vec![13, 64, 64]);
        let want = torch_to_head(&t, p);
        let gpu = rel_l2(&head_of(&out[0][crop]), &want);
        eprintln!("object {obj}: GPU vs PyTorch rel L2 {gpu:.2e}");
        assert!(gpu <= TOL, "object {obj}: GPU vs PyTorch {gpu}");
        if obj == 0 {
            // The f64 reference against PyTorch too (one object keeps the suite short).
            let reference = cpu::query_net(&member, obj, &Act::from_f32(3, 64, 64, x));
            let cpu_err = rel_l2(&act_to_head(&reference).iter().map(|&v| v as f32).collect::<Vec<_>>(), &want);
            eprintln!("object {obj}: CPU f64 vs PyTorch {cpu_err:.2e}");
            assert!(cpu_err <= TOL, "object {obj}: CPU vs PyTorch {cpu_err}");
        }
    }
    // SurfEmb's rotation ensemble (infer_cnn) of input0 with object 0.
    let rot = ens.forward_rotation_ensemble(ctx, &[Crop { object: 0, input: &x0 }]).expect("rot");
    let (_, t) = read_npy_f32(common::data("nets/out_rot0.npy")).expect("out_rot0");
    let e = rel_l2(&head_of(&rot[0][0]), &torch_to_head(&t, p));
    assert!(e <= TOL, "rotation ensemble vs PyTorch {e}");
    // Keys.
    let (_, pts) = read_npy_f32(common::data("nets/points.npy")).expect("points");
    for obj in 0..2 {
        let (shape, want) = read_npy_f32(common::data(&format!("nets/keys{obj}.npy"))).expect("keys");
        assert_eq!(shape, vec![256, 12]);
        let want: Vec<f64> = want.iter().map(|&v| v as f64).collect();
        let gpu = ens.keys(ctx, obj, &pts).expect("keys")[0].read(ctx).expect("read");
        let c = cpu::siren(&member.sirens[obj], &pts);
        let (eg, ec) = (rel_l2(&gpu, &want), rel_l2(&c.iter().map(|&v| v as f32).collect::<Vec<_>>(), &want));
        eprintln!("keys {obj}: GPU vs PyTorch {eg:.2e}, CPU vs PyTorch {ec:.2e}");
        assert!(eg <= TOL && ec <= TOL, "keys {obj}: {eg} {ec}");
    }
}

#[test]
fn pytorch_checkpoint_loads_with_shared_storages_and_views() {
    let path = common::data("nets/reduced.ckpt");
    let ck = torch_ckpt::read_checkpoint(&path).expect("checkpoint");
    assert_eq!(ck.hyper_parameters["n_objs"], 2);
    assert_eq!(ck.hyper_parameters["mlp_name"], "siren");
    assert_eq!(ck.hyper_parameters["lr_mlp"].as_f64(), Some(3e-5));
    let sd = &ck.state_dict;
    for (k, t) in sd {
        if k.ends_with("num_batches_tracked") {
            assert!(t.shape.is_empty(), "{k}: {:?}", t.shape);
            continue;
        }
        let name = k.replace("cnn.base_model.conv1", "cnn.layer0.0").replace("cnn.base_model.bn1", "cnn.layer0.1");
        if k == "extra.transposed" {
            continue;
        }
        assert_eq!(t.data, formula_tensor(&name, &t.shape), "{k}: values differ from the formula");
    }
    assert_eq!(sd["cnn.base_model.conv1.weight"], sd["cnn.layer0.0.weight"]);
    // The non-contiguous view (W.t(), strides (1, 256)) reads as the transpose.
    let w = &sd["mlps.0.net.3.weight"];
    let t = &sd["extra.transposed"];
    assert_eq!(t.shape, vec![256, 12]);
    for i in 0..12 {
        for j in 0..256 {
            assert_eq!(t.data[j * 12 + i], w.data[i * 256 + j]);
        }
    }
    // As a member it is incomplete: the error names the first missing key.
    let e = MemberWeights::from_state_dict(sd, &path).expect_err("incomplete");
    assert!(e.to_string().contains("cnn.layer1.1.0.conv1.weight") && e.to_string().contains("missing"), "{e}");
}

// ---- per-layer GPU vs f64 reference ----------------------------------------------------------------------------

fn rand_vec(rng: &mut CounterRng, n: usize, scale: f64) -> Vec<f32> {
    (0..n).map(|_| ((rng.next_f64() * 2.0 - 1.0) * scale) as f32).collect()
}

fn rand_conv(rng: &mut CounterRng, cout: usize, cin: usize, k: usize, stride: usize) -> Conv {
    let s = (6.0 / (cin * k * k) as f64).sqrt();
    Conv { cout, cin, k, stride, pad: k / 2, w: rand_vec(rng, cout * cin * k * k, s), b: rand_vec(rng, cout, 0.3) }
}

#[allow(clippy::too_many_arguments)]
fn run_conv(
    kernel: ConvKernel,
    c: &Conv,
    x: &[f32],
    n_img: usize,
    hw: usize,
    layout: OutLayout,
    act: Activation,
    res: Option<&[f32]>,
    out_len: usize,
) -> Vec<f32> {
    let ctx = ctx();
    let g = GpuConv::upload(ctx, c, "test conv").expect("upload");
    let xb = GpuBuffer::from_slice(ctx, "x", x).expect("x");
    let yb = GpuBuffer::filled(ctx, "y", out_len, f32::NAN).expect("y");
    let rb = res.map(|r| GpuBuffer::from_slice(ctx, "res", r).expect("res"));
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let call = ConvCall {
        conv: &g,
        x: &xb.buffer,
        h_in: hw,
        w_in: hw,
        in_img_stride: c.cin * hw * hw,
        img_base: 0,
        n_img,
        y: &yb.buffer,
        layout,
        act,
        residual: rb.as_ref().map(|b| &b.buffer),
    };
    record_conv(ctx, &mut enc, kernel, &call).expect("record");
    ctx.submit([enc.finish()]);
    yb.read(ctx).expect("read")
}

fn cpu_conv_images(c: &Conv, x: &[f32], n_img: usize, hw: usize) -> Vec<Act> {
    (0..n_img)
        .map(|i| cpu::conv2d(&Act::from_f32(c.cin, hw, hw, &x[i * c.cin * hw * hw..(i + 1) * c.cin * hw * hw]), c))
        .collect()
}

#[test]
fn conv_kernels_match_reference_per_layer_kind() {
    let mut rng = CounterRng::new(common::seed("conv_kernels_match_reference_per_layer_kind"), [0; 3]);
    // (cout, cin, k, stride, side): the stem, a 3×3 with cout > 64 (two row tiles), a strided 1×1 downsample.
    for &(cout, cin, k, s, hw) in &[(64, 3, 7, 2, 30), (72, 40, 3, 1, 13), (96, 48, 1, 2, 18)] {
        let c = rand_conv(&mut rng, cout, cin, k, s);
        let n_img = 2;
        let x = rand_vec(&mut rng, n_img * cin * hw * hw, 1.0);
        let refs = cpu_conv_images(&c, &x, n_img, hw);
        let ho = refs[0].h;
        let np = ho * ho;
        let res = rand_vec(&mut rng, n_img * cout * np, 1.0);
        for kernel in [ConvKernel::Tiled, ConvKernel::Naive] {
            // CHW into channels [5, 5 + cout) of a wider buffer, + residual, ReLU: the rest must stay NaN.
            let stride_img = (cout + 7) * np;
            let y = run_conv(
                kernel,
                &c,
                &x,
                n_img,
                hw,
                OutLayout::Chw { c_offset: 5, img_stride: stride_img as u32 },
                Activation::Relu,
                Some(&res),
                n_img * stride_img,
            );
            let mut got = Vec::new();
            let mut want = Vec::new();
            for i in 0..n_img {
                for (j, v) in y[i * stride_img..(i + 1) * stride_img].iter().enumerate() {
                    let ch = j / np;
                    if (5..5 + cout).contains(&ch) {
                        got.push(*v);
                        let r = refs[i].data[j - 5 * np] + res[i * cout * np + j - 5 * np] as f64;
                        want.push(r.max(0.0));
                    } else {
                        assert!(v.is_nan(), "{kernel:?}: element {j} outside the channel slice was written");
                    }
                }
            }
            let e = rel_l2(&got, &want);
            assert!(e <= TOL, "{kernel:?} conv {cout}×{cin}×{k}/{s} at {hw}: rel L2 {e}");
        }
        // Pixel-major with sine (the SIREN path) and the head layout.
        let y = run_conv(
            ConvKernel::Tiled,
            &c,
            &x,
            n_img,
            hw,
            OutLayout::PixelMajor,
            Activation::Sine(3.0),
            None,
            n_img * cout * np,
        );
        let want: Vec<f64> = (0..n_img)
            .flat_map(|i| {
                let r = &refs[i];
                (0..np).flat_map(move |p| (0..cout).map(move |m| (3.0 * r.data[m * np + p]).sin()))
            })
            .collect();
        assert!(rel_l2(&y, &want) <= TOL, "pixel-major sine: {}", rel_l2(&y, &want));
        let y =
            run_conv(ConvKernel::Tiled, &c, &x, n_img, hw, OutLayout::Head, Activation::None, None, n_img * cout * np);
        let want: Vec<f64> = (0..n_img)
            .flat_map(|i| {
                let r = &refs[i];
                let plane = (0..np).map(move |p| r.data[p]);
                plane.chain((0..np).flat_map(move |p| (1..cout).map(move |m| r.data[m * np + p])))
            })
            .collect();
        assert!(rel_l2(&y, &want) <= TOL, "head layout: {}", rel_l2(&y, &want));
    }
}

fn run_resample(op: Resample, x: &[f32], c: usize, hw: usize, n_img: usize) -> Vec<f32> {
    let ctx = ctx();
    let ho = ResampleCall::out_size(op, hw);
    let xb = GpuBuffer::from_slice(ctx, "x", x).expect("x");
    let yb = GpuBuffer::filled(ctx, "y", n_img * c * ho * ho, f32::NAN).expect("y");
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let call = ResampleCall {
        op,
        x: &xb.buffer,
        y: &yb.buffer,
        c,
        h_in: hw,
        w_in: hw,
        img_base: 0,
        n_img,
        out_c_offset: 0,
        out_img_stride: c * ho * ho,
    };
    record_resample(ctx, &mut enc, &call).expect("record");
    ctx.submit([enc.finish()]);
    yb.read(ctx).expect("read")
}

#[test]
fn upsample_matches_pytorch_literal_and_reference() {
    // F.interpolate([[1, 2], [3, 4]], scale_factor=2, mode='bilinear', align_corners=False) in torch 2.15:
    let want: [f32; 16] = [1.0, 1.25, 1.75, 2.0, 1.5, 1.75, 2.25, 2.5, 2.5, 2.75, 3.25, 3.5, 3.0, 3.25, 3.75, 4.0];
    let got = run_resample(Resample::Upsample2, &[1.0, 2.0, 3.0, 4.0], 1, 2, 1);
    assert_eq!(got, want);
    let cpu = cpu::upsample2(&Act::from_f32(1, 2, 2, &[1.0, 2.0, 3.0, 4.0]));
    assert_eq!(cpu.data, want.iter().map(|&v| v as f64).collect::<Vec<_>>());
    let mut rng = CounterRng::new(common::seed("upsample_matches_pytorch_literal_and_reference"), [0; 3]);
    let (c, hw, n) = (37, 11, 3);
    let x = rand_vec(&mut rng, n * c * hw * hw, 2.0);
    let y = run_resample(Resample::Upsample2, &x, c, hw, n);
    let want: Vec<f64> = (0..n)
        .flat_map(|i| cpu::upsample2(&Act::from_f32(c, hw, hw, &x[i * c * hw * hw..(i + 1) * c * hw * hw])).data)
        .collect();
    assert!(rel_l2(&y, &want) <= 1e-6, "{}", rel_l2(&y, &want));
}

#[test]
fn maxpool_matches_reference() {
    // Hand case: 3×3 input 1..9, pool 3×3/2 pad 1 → 2×2 [5, 6, 8, 9].
    let x: Vec<f32> = (1..=9).map(|v| v as f32).collect();
    assert_eq!(run_resample(Resample::MaxPool, &x, 1, 3, 1), vec![5.0, 6.0, 8.0, 9.0]);
    let mut rng = CounterRng::new(common::seed("maxpool_matches_reference"), [0; 3]);
    let (c, hw, n) = (19, 17, 2);
    let x = rand_vec(&mut rng, n * c * hw * hw, 1.0); // negative values: −∞ padding matters
    let y = run_resample(Resample::MaxPool, &x, c, hw, n);
    let want: Vec<f64> = (0..n)
        .flat_map(|i| cpu::maxpool3s2(&Act::from_f32(c, hw, hw, &x[i * c * hw * hw..(i + 1) * c * hw * hw])).data)
        .collect();
    assert_eq!(y.iter().map(|&v| v as f64).collect::<Vec<_>>(), want);
}

// ---- whole nets -----------------------------------------------------------------------------------------------

#[test]
fn ensemble_forward_matches_reference_chunked_and_grouped() {
    let ctx = ctx();
    let seed = common::seed("ensemble_forward_matches_reference_chunked_and_grouped");
    let members: Vec<MemberWeights> = (0..2).map(|m| init::init_member(seed, m, 2)).collect();
    let mut rng = CounterRng::new(seed, [9, 0, 0]);
    let res = 32;
    let inputs: Vec<Vec<f32>> = (0..3).map(|_| rand_vec(&mut rng, 3 * res * res, 2.0)).collect();
    let objs = [1usize, 0, 1];
    let crops: Vec<Crop> = inputs.iter().zip(objs).map(|(x, object)| Crop { object, input: x }).collect();
    // Chunks of 2 crops: crop order 1,0,1 is regrouped by object and split across chunks.
    let ens = Ensemble::new(ctx, &members).expect("upload").with_max_chunk(2);
    let out = ens.forward(ctx, &crops).expect("forward").read(ctx).expect("read");
    for (m, member) in members.iter().enumerate() {
        for (b, c) in crops.iter().enumerate() {
            let r = cpu::query_net(member, c.object, &Act::from_f32(3, res, res, c.input));
            let e = rel_l2(&head_of(&out[m][b]), &act_to_head(&r));
            assert!(e <= TOL, "member {m} crop {b}: rel L2 {e}");
        }
    }
    // (The naive kernel is compared with the reference per layer in conv_kernels_match_reference_per_layer_kind.)
    let mem = ens.memory(ctx);
    assert_eq!(mem.workspace_chunk, 2);
    assert!(mem.weights_bytes_per_member[0] > 4 * 17_000_000);
}

/// The rotation kernels on `n_crops` crops of side `n` (input rotation when `inputs`, else the average), the output
/// poisoned with NaN; `max_binding_bytes` lowers the split limit.
fn run_rotate(inputs: bool, x: &[f32], n: usize, n_crops: usize, max_binding_bytes: Option<u64>) -> Vec<f32> {
    let ctx = ctx();
    let limits = match max_binding_bytes {
        Some(b) => ctx.with_work_limits(posemble::gpu::WorkLimits { max_binding_bytes: b, ..ctx.work_limits }),
        None => ctx.work_limits,
    };
    let out_len = if inputs { 4 * n_crops * 3 * n * n } else { n_crops * 13 * n * n };
    let xb = GpuBuffer::from_slice(ctx, "x", x).expect("x");
    let yb = GpuBuffer::filled(ctx, "y", out_len, f32::NAN).expect("y");
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    if inputs {
        rotate::record_rotate_inputs(ctx, &mut enc, &xb.buffer, &yb.buffer, 3, n, n_crops, &limits).expect("record");
    } else {
        rotate::record_rotation_average(ctx, &mut enc, &xb.buffer, &yb.buffer, n, n_crops, &limits).expect("record");
    }
    ctx.submit([enc.finish()]);
    yb.read(ctx).expect("read")
}

#[test]
fn rotation_kernels_match_reference() {
    // Hand case: [[1, 2], [3, 4]] rotated 90° clockwise (torch.rot90 k = 3, SurfEmb's rotation 1) is [[3, 1], [4, 2]].
    let x: Vec<f32> = (0..12).map(|v| [1.0, 2.0, 3.0, 4.0][v % 4]).collect();
    let y = run_rotate(true, &x, 2, 1, None);
    assert_eq!(y[12..16], [3.0, 1.0, 4.0, 2.0]);
    assert_eq!(y[24..28], [4.0, 3.0, 2.0, 1.0]);
    assert_eq!(y[36..40], [2.0, 4.0, 1.0, 3.0]);
    // Seeded inputs above one workgroup, odd side; outputs poisoned with NaN.
    let mut rng = CounterRng::new(common::seed("rotation_kernels_match_reference"), [0; 3]);
    let (n, b) = (37, 2);
    let x = rand_vec(&mut rng, b * 3 * n * n, 2.0);
    assert_eq!(run_rotate(true, &x, n, b, None), cpu::rotate_inputs(&x, 3, n), "rotated inputs (a permutation: exact)");
    let o = rand_vec(&mut rng, 4 * b * 13 * n * n, 3.0);
    let got = run_rotate(false, &o, n, b, None);
    let want = cpu::rotation_average(&o, n);
    let e = rel_l2(&got, &want);
    assert!(e <= 1e-7, "rotation average: rel L2 {e}");
    // The split path: 3 crops of side 32 with bindings of 2 crops (groups 2 + 1, aligned offsets).
    let (n, b) = (32, 3);
    let x = rand_vec(&mut rng, b * 3 * n * n, 2.0);
    let y = run_rotate(true, &x, n, b, Some(2 * 16 * 3 * (n * n) as u64));
    assert_eq!(y, cpu::rotate_inputs(&x, 3, n), "rotated inputs, split");
    let o = rand_vec(&mut rng, 4 * b * 13 * n * n, 3.0);
    let got = run_rotate(false, &o, n, b, Some(2 * 16 * 13 * (n * n) as u64));
    let e = rel_l2(&got, &cpu::rotation_average(&o, n));
    assert!(e <= 1e-7, "rotation average, split: rel L2 {e}");
}

#[test]
fn memory_budget_chunks_and_rotation_ensemble_on_device() {
    let ctx = ctx();
    let seed = common::seed("memory_budget_chunks_and_rotation_ensemble_on_device");
    let member = init::init_member(seed, 0, 2);
    let mut rng = CounterRng::new(seed, [5, 0, 0]);
    let res = 32;
    let inputs: Vec<Vec<f32>> = (0..2).map(|_| rand_vec(&mut rng, 3 * res * res, 2.0)).collect();
    let objs = [1usize, 0];
    // The 8 rotated crops (crop b's rotation k at 4b + k), through the plain forward in one chunk.
    let rotated: Vec<Vec<f32>> = inputs
        .iter()
        .flat_map(|x| cpu::rotate_inputs(x, 3, res).chunks_exact(3 * res * res).map(|c| c.to_vec()).collect::<Vec<_>>())
        .collect();
    let rcrops: Vec<Crop> = rotated.iter().enumerate().map(|(i, x)| Crop { object: objs[i / 4], input: x }).collect();
    let big = Ensemble::new(ctx, std::slice::from_ref(&member)).expect("upload");
    let one_chunk = big.forward(ctx, &rcrops).expect("forward").data.read(ctx).expect("read");
    assert_eq!(big.memory(ctx).last_forward_chunks, 1);
    // A budget of 3 crops: 3 chunks, bit-identical outputs.
    let per = posemble::nets::query_net::Workspace::bytes_per_crop(res, 64);
    let small = Ensemble::new(ctx, std::slice::from_ref(&member)).expect("upload").with_memory_budget(3 * per + 100);
    let est = small.memory_estimate(ctx, res, 8).expect("estimate");
    assert_eq!((est.chunk, est.chunks, est.workspace_bytes), (3, 3, 3 * per));
    assert_eq!(est.total_bytes, est.weights_bytes + 3 * per + 8 * 4 * (3 + 13) * (res * res) as u64);
    let chunked = small.forward(ctx, &rcrops).expect("forward").data.read(ctx).expect("read");
    let mem = small.memory(ctx);
    assert_eq!((mem.last_forward_chunks, mem.workspace_chunk), (3, 3));
    assert_eq!(mem.workspace_bytes, 3 * per, "bytes_per_crop agrees with what Workspace::new allocates");
    assert!(one_chunk.iter().zip(&chunked).all(|(a, b)| a.to_bits() == b.to_bits()), "chunked outputs differ");
    // The rotation ensemble on the device (the 8 rotated crops straddle the chunks) against the f64 average of
    // the plain forward's outputs; crop order 1, 0 is regrouped by object and restored.
    let crops: Vec<Crop> = inputs.iter().zip(objs).map(|(x, object)| Crop { object, input: x }).collect();
    let rot = small.forward_rotation_ensemble(ctx, &crops).expect("rotation ensemble");
    assert_eq!(small.memory(ctx).last_forward_chunks, 3);
    let want = cpu::rotation_average(&one_chunk, res);
    let p13 = 13 * res * res;
    for b in 0..2 {
        let e = rel_l2(&head_of(&rot[0][b]), &want[b * p13..(b + 1) * p13]);
        assert!(e <= 1e-7, "crop {b}: device rotation ensemble vs reference average: rel L2 {e}");
    }
    // Not even one crop fits: a clear error.
    let tiny = small.with_memory_budget(per - 1);
    let e = tiny.forward(ctx, &crops[..1]).err().expect("over budget accepted");
    assert!(e.to_string().contains("budget") && e.to_string().contains(&per.to_string()), "{e}");
    // At 224² one crop needs about 83 MB of workspace; the default budget (≤ 1 GiB) holds at least a few.
    let est = big.memory_estimate(ctx, 224, 16).expect("estimate 224");
    assert!((80_000_000..86_000_000).contains(&est.workspace_bytes_per_crop), "{est:?}");
    assert!(est.chunk >= 1 && est.workspace_bytes <= big.workspace_budget_bytes(ctx), "{est:?}");
}

#[test]
fn key_cache_computes_once_and_matches_fresh_keys() {
    let ctx = ctx();
    let seed = common::seed("key_cache_computes_once_and_matches_fresh_keys");
    let members: Vec<MemberWeights> = (0..2).map(|m| init::init_member(seed, m, 2)).collect();
    let mut ens = Ensemble::new(ctx, &members).expect("upload");
    let mut rng = CounterRng::new(seed, [1, 0, 0]);
    let n = 300; // above one workgroup of 64 points
    let pts = rand_vec(&mut rng, 3 * n, 0.9);
    assert!(ens.cached_keys(0, 1).is_none());
    assert!(ens.read_cached_keys(ctx, 0, 1).expect_err("not cached").to_string().contains("cache_keys"));
    assert_eq!(ens.cache_keys(ctx, 1, &pts).expect("cache").len(), 2);
    assert_eq!(ens.key_evaluations(), 2, "one evaluation per member");
    ens.cache_keys(ctx, 1, &pts).expect("cache again");
    assert_eq!(ens.key_evaluations(), 2, "a second call with the same points recomputes nothing");
    let fresh = ens.keys(ctx, 1, &pts).expect("keys");
    for (m, f) in fresh.iter().enumerate() {
        let cached = ens.read_cached_keys(ctx, m, 1).expect("read");
        assert_eq!(cached.len(), n * 12);
        assert_eq!(cached, f.read(ctx).expect("read"), "member {m}: cached keys differ from fresh ones");
        let e = rel_l2(&cached, &cpu::siren(&members[m].sirens[1], &pts));
        assert!(e <= TOL, "member {m}: keys vs f64 reference {e}");
    }
    assert_eq!(ens.memory(ctx).key_cache_bytes, 2 * (n * 12 * 4) as u64);
    // Other points replace the entry; another object adds one.
    ens.cache_keys(ctx, 1, &pts[..3 * 100]).expect("other points");
    assert_eq!((ens.key_evaluations(), ens.cached_keys(1, 1).map(|b| b.len())), (4, Some(100 * 12)));
    ens.cache_keys(ctx, 0, &pts).expect("object 0");
    assert_eq!(ens.key_evaluations(), 6);
    assert!(ens.cache_keys(ctx, 2, &pts).is_err(), "object out of range");
    assert!(ens.read_cached_keys(ctx, 2, 0).is_err(), "member out of range");
    ens.clear_key_cache();
    assert!(ens.cached_keys(0, 0).is_none());
}

/// The full-size check: one 224² crop against the f64 reference. About 29 GFLOP each way: minutes on lavapipe in
/// the debug profile, so it is ignored in the suite; run it with
/// `cargo test --test it -- --ignored nets::full_size_224`.
#[test]
#[ignore = "minutes on lavapipe; run with --ignored"]
fn full_size_224_forward_matches_reference() {
    let ctx = ctx();
    let seed = common::seed("full_size_224_forward_matches_reference");
    let member = init::init_member(seed, 0, 1);
    let mut rng = CounterRng::new(seed, [2, 0, 0]);
    let res = 224;
    let x = rand_vec(&mut rng, 3 * res * res, 2.0);
    let ens = Ensemble::new(ctx, std::slice::from_ref(&member)).expect("upload");
    let t = std::time::Instant::now();
    let out = ens.forward(ctx, &[Crop { object: 0, input: &x }]).expect("forward").read(ctx).expect("read");
    let t_gpu = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    let r = cpu::query_net(&member, 0, &Act::from_f32(3, res, res, &x));
    let t_cpu = t.elapsed().as_secs_f64();
    let e = rel_l2(&head_of(&out[0][0]), &act_to_head(&r));
    eprintln!(
        "224²: {:.1} GFLOP; GPU {t_gpu:.1} s, CPU f64 reference {t_cpu:.1} s; rel L2 {e:.2e}",
        ens.flops_per_crop(res) as f64 / 1e9
    );
    assert!(e <= TOL, "224² forward vs f64 reference: rel L2 {e}");
}

#[test]
fn single_decoder_checkpoint_selects_surfembs_channels() {
    // A single decoder with 2·13 outputs: object i's head is channel i and channels 2 + 12 i + [0, 12).
    let mut sd = formula_state_dict();
    let keys: Vec<String> = sd.keys().filter(|k| k.starts_with("cnn.decoder1_")).cloned().collect();
    for k in keys {
        sd.remove(&k);
    }
    sd.insert(
        "cnn.decoder0_conv_last.weight".into(),
        Tensor { shape: vec![26, 64, 1, 1], data: formula_tensor("w26", &[26, 64, 1, 1]) },
    );
    sd.insert("cnn.decoder0_conv_last.bias".into(), Tensor { shape: vec![26], data: formula_tensor("b26", &[26]) });
    let m = MemberWeights::from_state_dict(&sd, std::path::Path::new("single")).expect("single decoder");
    assert_eq!(m.decoders.len(), 1);
    assert_eq!(m.heads.len(), 2);
    let w = formula_tensor("w26", &[26, 64, 1, 1]);
    let h1 = &m.heads[1].conv_last;
    assert_eq!(h1.w[..64], w[64..128]); // mask logit of object 1 = channel 1
    assert_eq!(h1.w[64..128], w[(2 + 12) * 64..(2 + 12 + 1) * 64]); // its first query channel = 2 + 12
    assert_eq!(h1.b[12], formula_tensor("b26", &[26])[2 + 12 + 11]);
}

// ---- weights: init, safetensors, errors ---------------------------------------------------------------------

#[test]
fn init_is_deterministic_and_follows_the_paper() {
    let a = init::init_member(5, 0, 1);
    assert_eq!(a, init::init_member(5, 0, 1));
    assert_ne!(a.encoder.conv1.conv.w, init::init_member(5, 1, 1).encoder.conv1.conv.w);
    // He normal: std √(2/fan_in) (conv_up3: fan_in 768·9); SIREN bounds.
    let w = &a.decoders[0].up[0].w;
    let std = (w.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / w.len() as f64).sqrt();
    let want = (2.0f64 / (768.0 * 9.0)).sqrt();
    assert!((std / want - 1.0).abs() < 0.01, "std {std} vs {want}");
    let s = &a.sirens[0].layers;
    let max = |v: &[f32]| v.iter().fold(0f32, |m, x| m.max(x.abs()));
    assert!(max(&s[0].w) <= 1.0 / 3.0 && max(&s[0].w) > 0.33);
    let hb = ((6.0f64 / 256.0).sqrt() / 30.0) as f32;
    assert!(max(&s[1].w) <= hb && max(&s[1].w) > 0.99 * hb);
    assert!(a.encoder.conv1.bn.var.iter().all(|&v| v == 1.0));
    let dir = common::tmp_dir("nets_init");
    let paths = init::init_ensemble(&dir, 2, 1, 5).expect("write");
    assert_eq!(weights::load_member(&paths[0]).expect("load"), a);
    assert_eq!(weights::member_paths(&[&dir]).expect("dir"), paths);
}

#[test]
fn bad_weight_files_give_clear_errors() {
    let dir = common::tmp_dir("nets_bad_weights");
    let good = std::fs::read(common::data("nets/reduced.ckpt")).expect("ckpt");
    // Truncated zip.
    let p = dir.join("trunc.ckpt");
    std::fs::write(&p, &good[..good.len() / 2]).expect("write");
    let e = weights::read_state_dict(&p).expect_err("truncated");
    assert!(e.to_string().contains("trunc.ckpt"), "{e}");
    // Wrong magic.
    let p = dir.join("junk.safetensors");
    std::fs::write(&p, b"hello, not weights at all").expect("write");
    let e = weights::read_state_dict(&p).expect_err("junk");
    assert!(matches!(e, Error::Parse { .. }) && e.to_string().contains("junk.safetensors"), "{e}");
    let p = dir.join("tiny.ckpt");
    std::fs::write(&p, b"PK").expect("write");
    assert!(weights::read_state_dict(&p).expect_err("tiny").to_string().contains("magic"));
    // Wrong shape: names the key and both shapes.
    let mut sd = formula_state_dict();
    sd.get_mut("cnn.decoder1_conv_up2.0.weight").expect("key").shape = vec![256, 640, 1, 9];
    let e = MemberWeights::from_state_dict(&sd, std::path::Path::new("m.safetensors")).expect_err("shape");
    let s = e.to_string();
    assert!(
        s.contains("cnn.decoder1_conv_up2.0.weight")
            && s.contains("[256, 640, 3, 3]")
            && s.contains("[256, 640, 1, 9]"),
        "{s}"
    );
    // NaN weight.
    let mut sd = formula_state_dict();
    sd.get_mut("mlps.1.net.2.linear.bias").expect("key").data[7] = f32::NAN;
    let s = MemberWeights::from_state_dict(&sd, std::path::Path::new("m")).expect_err("nan").to_string();
    assert!(s.contains("mlps.1.net.2.linear.bias") && s.contains("index 7"), "{s}");
    // Unexpected key and a missing decoder in the middle.
    let mut sd = formula_state_dict();
    sd.insert("cnn.decoder0_conv_up9.0.weight".into(), Tensor { shape: vec![1], data: vec![0.0] });
    assert!(MemberWeights::from_state_dict(&sd, std::path::Path::new("m"))
        .expect_err("extra")
        .to_string()
        .contains("conv_up9"));
    let mut sd = formula_state_dict();
    sd.remove("cnn.decoder0_conv_last.weight");
    let s = MemberWeights::from_state_dict(&sd, std::path::Path::new("m")).expect_err("gap").to_string();
    assert!(s.contains("cnn.decoder0_conv_last.weight"), "{s}");
    // Inputs: wrong size, bad object.
    let ctx = ctx();
    let ens = Ensemble::new(ctx, &[init::init_member(1, 0, 1)]).expect("upload");
    let x = vec![0f32; 3 * 40 * 40];
    assert!(ens.forward(ctx, &[Crop { object: 0, input: &x }]).is_err());
    let x = vec![0f32; 3 * 32 * 32];
    let e = ens.forward(ctx, &[Crop { object: 3, input: &x }]).err().expect("bad object accepted");
    assert!(e.to_string().contains("object"), "{e}");
}

// ---- CLI ------------------------------------------------------------------------------------------------------

fn posemble(args: &[&str]) -> (i32, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_posemble")).args(args).output().expect("run posemble");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

#[test]
fn cli_init_forward_keys() {
    let dir = common::tmp_dir("nets_cli");
    let d = |f: &str| dir.join(f).to_string_lossy().into_owned();
    let (code, _, err) =
        posemble(&["init-ensemble", "--members", "2", "--objects", "1", "--seed", "3", "--out", &d("ens")]);
    assert_eq!(code, 0, "{err}");
    let x = vec![0.25f32; 3 * 32 * 32];
    posemble::io::npy::write_npy_f32(dir.join("x.npy"), &[3, 32, 32], &x).expect("npy");
    let (code, out, err) = posemble(&[
        "forward",
        "--weights",
        &d("ens"),
        "--object-index",
        "0",
        "--input",
        &d("x.npy"),
        "--out",
        &d("fwd"),
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    assert_eq!(v["members"].as_array().map(|a| a.len()), Some(2));
    let (shape, m) = read_npy_f32(dir.join("fwd/mask_logits.npy")).expect("mask");
    assert_eq!(shape, vec![2, 32, 32]);
    let (shape, _) = read_npy_f32(dir.join("fwd/query.npy")).expect("query");
    assert_eq!(shape, vec![2, 32, 32, 12]);
    // Member 0 through the library gives the same numbers.
    let ctx = ctx();
    let ens = Ensemble::new(ctx, &[init::init_member(3, 0, 1)]).expect("upload");
    let o = ens.forward(ctx, &[Crop { object: 0, input: &x }]).expect("fwd").read(ctx).expect("read");
    assert_eq!(o[0][0].mask_logits, m[..32 * 32]);
    posemble::io::npy::write_npy_f32(dir.join("p.npy"), &[5, 3], &[0.1f32; 15]).expect("npy");
    let (code, _, err) = posemble(&[
        "keys",
        "--weights",
        &d("ens/member_01.safetensors"),
        "--object-index",
        "0",
        "--points",
        &d("p.npy"),
        "--out",
        &d("k.npy"),
    ]);
    assert_eq!(code, 0, "{err}");
    let (shape, k) = read_npy_f32(dir.join("k.npy")).expect("keys");
    assert_eq!(shape, vec![5, 12]);
    let c = cpu::siren(&init::init_member(3, 1, 1).sirens[0], &[0.1f32; 15]);
    assert!(rel_l2(&k, &c) <= TOL);
    // Errors name the file.
    let (code, _, err) = posemble(&[
        "forward",
        "--weights",
        &d("x.npy"),
        "--object-index",
        "0",
        "--input",
        &d("x.npy"),
        "--out",
        &d("f2"),
    ]);
    assert_eq!(code, 1);
    assert!(err.contains("x.npy"), "{err}");
}
