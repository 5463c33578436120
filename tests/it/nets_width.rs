//! Width-generic networks: members of width multiplier w ∈ {1, ½, ¼, ⅛} and SIREN hidden widths other than 256
//! ([`NetShape`]). The channel counts against hand values, the initialisation's bounds at the new widths, the widths
//! read back from saved safetensors (and clear errors naming file and key when a tensor disagrees), and the WGSL
//! query and key nets against the f64 reference (relative L2 ≤ 1e-4) with NaN-poisoned outputs, on He-init weights
//! and on weights perturbed so that BatchNorm is not the identity, with members of different widths in one ensemble.

use crate::{common, gpu_shared::ctx};
use posemble::gpu::GpuBuffer;
use posemble::nets::conv::ConvKernel;
use posemble::nets::cpu::{self, rel_l2, Act};
use posemble::nets::query_net::{QueryNet, Workspace};
use posemble::nets::weights::{self, BatchNorm, MemberWeights, NetShape, StateDict, Tensor};
use posemble::nets::{init, Crop, Ensemble, KeyNet};
use posemble::rng::CounterRng;
use std::collections::BTreeMap;
use std::path::Path;

const TOL: f64 = 1e-4;

fn shape(w: f64, h: usize) -> NetShape {
    NetShape::from_width(w, h).expect("allowed shape")
}

fn rand_vec(rng: &mut CounterRng, n: usize, scale: f64) -> Vec<f32> {
    (0..n).map(|_| ((rng.next_f64() * 2.0 - 1.0) * scale) as f32).collect()
}

fn uniform(rng: &mut CounterRng, lo: f64, hi: f64) -> f32 {
    (lo + (hi - lo) * rng.next_f64()) as f32
}

fn perturb_bn(bn: &mut BatchNorm, rng: &mut CounterRng) {
    bn.gamma.iter_mut().for_each(|v| *v = uniform(rng, 0.6, 1.4));
    bn.beta.iter_mut().for_each(|v| *v = uniform(rng, -0.2, 0.2));
    bn.mean.iter_mut().for_each(|v| *v = uniform(rng, -0.2, 0.2));
    bn.var.iter_mut().for_each(|v| *v = uniform(rng, 0.5, 2.0));
}

/// Non-trivial BatchNorm statistics in every encoder layer and non-zero decoder/head biases.
fn perturb(m: &mut MemberWeights, seed: u64) {
    let mut rng = CounterRng::new(seed, [77, 0, 0]);
    perturb_bn(&mut m.encoder.conv1.bn, &mut rng);
    for blk in m.encoder.layers.iter_mut().flatten() {
        perturb_bn(&mut blk.conv1.bn, &mut rng);
        perturb_bn(&mut blk.conv2.bn, &mut rng);
        if let Some(d) = &mut blk.downsample {
            perturb_bn(&mut d.bn, &mut rng);
        }
    }
    for d in &mut m.decoders {
        for c in d.skip.iter_mut().chain(d.up.iter_mut()).chain([&mut d.original_size]) {
            c.b.iter_mut().for_each(|v| *v = uniform(&mut rng, -0.05, 0.05));
        }
    }
    for h in &mut m.heads {
        h.conv_last.b.iter_mut().for_each(|v| *v = uniform(&mut rng, -0.1, 0.1));
    }
}

fn member(seed: u64, m: u32, s: NetShape, perturbed: bool) -> MemberWeights {
    let mut w = init::init_member_with(seed, m, 2, s);
    if perturbed {
        perturb(&mut w, seed ^ m as u64);
    }
    w
}

/// The reference layout of a head output: mask plane, then H×W×12 queries.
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

// ---- shapes and init (no GPU) ---------------------------------------------------------------------------------

#[test]
fn shapes_scale_surfembs_channels() {
    // w = 1 is SurfEmb: the documented constants.
    let s = NetShape::SURFEMB;
    assert_eq!((s.base_ch, s.siren_hidden, s.width_multiplier()), (64, 256, 1.0));
    assert_eq!(s.layer_ch(), weights::LAYER_CH);
    assert_eq!(s.skip_ch(), weights::SKIP_CH);
    assert_eq!(s.up_ch(), weights::UP_CH);
    assert_eq!(s.original_size_ch(), (128, 64));
    assert_eq!(weights::SIREN_HIDDEN, 256);
    // w = 1/8 by hand: 8/8/16/32/64, conv_up3 (64 + 32) → 64, conv_up2 (64 + 16) → 32, conv_up1 (32 + 8) → 32,
    // conv_up0 (32 + 8) → 16, conv_original_size 16 → 8.
    let s = shape(0.125, 64);
    assert_eq!((s.base_ch, s.width_label()), (8, "1/8".to_string()));
    assert_eq!(s.layer_ch(), [8, 16, 32, 64]);
    assert_eq!(s.skip_ch(), [8, 8, 16, 32, 64]);
    assert_eq!(s.up_ch(), [(96, 64), (80, 32), (40, 32), (40, 16)]);
    assert_eq!(s.original_size_ch(), (16, 8));
    assert_eq!(s.siren_dims(), [(64, 3), (64, 64), (64, 64), (12, 64)]);
    assert_eq!(shape(0.5, 128).layer_ch(), [32, 64, 128, 256]);
    assert_eq!(shape(0.25, 128).base_ch, 16);
    // Not allowed: other multipliers, stem widths and SIREN widths.
    for w in [0.3, 2.0, 0.0625, f64::NAN] {
        let e = NetShape::from_width(w, 256).expect_err("width accepted");
        assert!(e.to_string().contains("0.125"), "{e}");
    }
    for b in [0, 48, 128, 4] {
        assert!(NetShape::new(b, 256).expect_err("stem accepted").to_string().contains("64·w"));
    }
    assert!(NetShape::new(8, 0).is_err() && NetShape::new(8, 5000).is_err() && NetShape::new(8, 5).is_ok());
    // Parameters of a w = 1/8, h = 64 member with one object, by hand (BN folded: conv weights + one bias per
    // channel): encoder 176 112, decoder + head 102 669, SIREN 9 356.
    let m = init::init_member_with(3, 0, 1, shape(0.125, 64));
    assert_eq!(m.parameter_count(), 176_112 + 102_669 + 9_356);
    assert_eq!((m.base_channels(), m.siren_hidden(), m.width_multiplier()), (8, 64, 0.125));
    assert_eq!(m.check_shape().expect("consistent"), shape(0.125, 64));
}

#[test]
fn init_follows_the_paper_at_every_width() {
    let s = shape(0.125, 64);
    let a = init::init_member_with(9, 0, 1, s);
    assert_eq!(a, init::init_member_with(9, 0, 1, s), "same seed, same member");
    assert_ne!(a.decoders[0].up[0].w, init::init_member_with(9, 1, 1, s).decoders[0].up[0].w);
    // He normal on conv_up3 (fan_in 96·9): std √(2/864) within 1 % over 55 296 draws.
    let w = &a.decoders[0].up[0].w;
    let std = (w.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / w.len() as f64).sqrt();
    let want = (2.0f64 / 864.0).sqrt();
    assert!((std / want - 1.0).abs() < 0.01, "std {std} vs {want}");
    // SIREN uniform with h = 64: first layer ±1/3 (bias ±1/√3), hidden and final ±√(6/64)/30 (bias ±1/8).
    let l = &a.sirens[0].layers;
    let max = |v: &[f32]| v.iter().fold(0f32, |m, x| m.max(x.abs())) as f64;
    let hw = (6.0f64 / 64.0).sqrt() / 30.0;
    assert!(max(&l[0].w) <= 1.0 / 3.0 && max(&l[0].w) > 0.3, "{}", max(&l[0].w));
    assert!(max(&l[0].b) <= 1.0 / 3f64.sqrt() + 1e-7 && max(&l[0].b) > 0.5);
    for layer in &l[1..] {
        assert!(max(&layer.w) <= hw + 1e-9 && max(&layer.w) > 0.98 * hw, "{} vs {hw}", max(&layer.w));
        // 64 hidden biases reach near the bound; the final layer has only 12.
        assert!(max(&layer.b) <= 0.125 + 1e-9 && max(&layer.b) > 0.06, "{}", max(&layer.b));
    }
    // At SurfEmb's widths the new entry point is the old one.
    assert_eq!(init::init_member_with(5, 0, 1, NetShape::SURFEMB), init::init_member(5, 0, 1));
}

// ---- safetensors: widths read back, errors ----------------------------------------------------------------------

fn save(sd: &StateDict, path: &Path) {
    weights::write_safetensors(path, sd, BTreeMap::new()).expect("write");
}

#[test]
fn safetensors_round_trip_infers_the_widths() {
    let dir = common::tmp_dir("nets_width_round_trip");
    // w = 1 with SIREN hidden 64 (one object keeps the file at 70 MB), and every smaller width.
    let cases = [(1.0, 64, 1), (0.5, 256, 2), (0.25, 128, 2), (0.125, 64, 2)];
    for (w, h, n_obj) in cases {
        let s = shape(w, h);
        let m = init::init_member_with(11, 0, n_obj, s);
        let sd = m.to_state_dict();
        let b = s.base_ch;
        let dims = |k: &str| sd[k].shape.clone();
        assert_eq!(dims("cnn.layer0.0.weight"), [b, 3, 7, 7]);
        assert_eq!(dims("cnn.layer4.0.downsample.0.weight"), [8 * b, 4 * b, 1, 1]);
        assert_eq!(dims("cnn.layer4.1.bn2.running_var"), [8 * b]);
        assert_eq!(dims("cnn.decoder0_conv_up3.0.weight"), [8 * b, 12 * b, 3, 3]);
        assert_eq!(dims("cnn.decoder0_conv_original_size.0.weight"), [b, 2 * b, 3, 3]);
        assert_eq!(dims("cnn.decoder0_conv_last.weight"), [13, b, 1, 1]);
        assert_eq!(dims("mlps.0.net.1.linear.weight"), [h, h]);
        assert_eq!(dims("mlps.0.net.3.weight"), [12, h]);
        let path = dir.join(format!("w{}_h{h}.safetensors", s.width_label().replace('/', "_")));
        save(&sd, &path);
        let back = weights::load_member(&path).expect("load");
        assert_eq!(back.net_shape(), s, "widths read back from {}", path.display());
        assert_eq!(back.width_multiplier(), w);
        assert_eq!(back, m, "round trip at width {w}, hidden {h}");
    }
    // The cnn.base_model.* encoder names (SurfEmb's duplicate) give the width too.
    let m = init::init_member_with(12, 0, 1, shape(0.125, 64));
    let renamed: StateDict = m
        .to_state_dict()
        .into_iter()
        .map(|(k, t)| {
            let k = k
                .replace("cnn.layer0.0.", "cnn.base_model.conv1.")
                .replace("cnn.layer0.1.", "cnn.base_model.bn1.")
                .replace("cnn.layer1.1.", "cnn.base_model.layer1.");
            let k = (2..=4).fold(k, |k, l| k.replace(&format!("cnn.layer{l}."), &format!("cnn.base_model.layer{l}.")));
            (k, t)
        })
        .collect();
    assert!(
        renamed.contains_key("cnn.base_model.layer1.0.conv1.weight"),
        "{:?}",
        renamed.keys().take(5).collect::<Vec<_>>()
    );
    let back = MemberWeights::from_state_dict(&renamed, Path::new("base_model")).expect("base_model names");
    assert_eq!(back, m);
}

/// Loads `sd` from a file named `name` in `dir` and returns the error text.
fn load_err(dir: &Path, name: &str, sd: &StateDict) -> String {
    let path = dir.join(name);
    save(sd, &path);
    let e = weights::load_member(&path).expect_err("inconsistent weights accepted").to_string();
    assert!(e.contains(name), "error does not name the file {name}: {e}");
    e
}

fn tensor(shape: &[usize]) -> Tensor {
    Tensor { shape: shape.to_vec(), data: vec![0.01; shape.iter().product()] }
}

#[test]
fn inconsistent_or_unknown_widths_give_errors_naming_file_and_key() {
    let dir = common::tmp_dir("nets_width_errors");
    let good = init::init_member_with(13, 0, 2, shape(0.25, 64)).to_state_dict();
    // A layer3 conv of width 1/2 in a width-1/4 member: the key, both shapes and the width.
    let mut sd = good.clone();
    sd.insert("cnn.layer3.0.conv2.weight".into(), tensor(&[128, 128, 3, 3]));
    let e = load_err(&dir, "mixed.safetensors", &sd);
    assert!(
        e.contains("cnn.layer3.0.conv2.weight")
            && e.contains("[64, 64, 3, 3]")
            && e.contains("[128, 128, 3, 3]")
            && e.contains("width 1/4"),
        "{e}"
    );
    // A decoder conv of the wrong width.
    let mut sd = good.clone();
    sd.insert("cnn.decoder1_conv_up0.0.weight".into(), tensor(&[32, 40, 3, 3]));
    let e = load_err(&dir, "decoder.safetensors", &sd);
    assert!(e.contains("cnn.decoder1_conv_up0.0.weight") && e.contains("[32, 80, 3, 3]"), "{e}");
    // Stem widths that are not 64·w for an allowed w.
    for c in [48usize, 128] {
        let mut sd = good.clone();
        sd.insert("cnn.layer0.0.weight".into(), tensor(&[c, 3, 7, 7]));
        let e = load_err(&dir, &format!("stem{c}.safetensors"), &sd);
        assert!(e.contains("cnn.layer0.0.weight") && e.contains(&format!("{c} stem channels")), "{e}");
    }
    // One SIREN layer of another hidden width; a SIREN of another width than SIREN 0; a zero width.
    let mut sd = good.clone();
    sd.insert("mlps.1.net.2.linear.weight".into(), tensor(&[64, 128]));
    let e = load_err(&dir, "siren_layer.safetensors", &sd);
    assert!(e.contains("mlps.1.net.2.linear.weight") && e.contains("[64, 64]") && e.contains("hidden width 64"), "{e}");
    let mut sd = good.clone();
    sd.insert("mlps.1.net.0.linear.weight".into(), tensor(&[128, 3]));
    let e = load_err(&dir, "siren_object.safetensors", &sd);
    assert!(e.contains("mlps.1.net.0.linear.weight") && e.contains("[64, 3]") && e.contains("[128, 3]"), "{e}");
    let mut sd = good.clone();
    sd.insert("mlps.0.net.0.linear.weight".into(), tensor(&[0, 3]));
    let e = load_err(&dir, "siren_zero.safetensors", &sd);
    assert!(e.contains("mlps.0.net.0.linear.weight") && e.contains("SIREN hidden width"), "{e}");
    // Members built in memory are checked too (before any upload).
    let mut m = init::init_member_with(13, 0, 2, shape(0.25, 64));
    m.decoders[1].up[2].cout = 48;
    let e = m.check_shape().expect_err("bad decoder").to_string();
    assert!(e.contains("decoder1.up2"), "{e}");
    let mut m = init::init_member_with(13, 0, 2, shape(0.25, 64));
    m.sirens[1] = init::init_member_with(13, 0, 1, shape(0.25, 128)).sirens[0].clone();
    let e = m.check_shape().expect_err("two SIREN widths").to_string();
    assert!(e.contains("SIREN 1") && e.contains("128"), "{e}");
    let mut m = init::init_member_with(13, 0, 1, shape(0.25, 64));
    m.encoder.layers[2][1].conv1.bn.var.pop();
    let e = m.check_shape().expect_err("short BN").to_string();
    assert!(e.contains("encoder.layer3.1.conv1") && e.contains("BatchNorm"), "{e}");
}

// ---- GPU vs the f64 reference -----------------------------------------------------------------------------------

/// Runs `net` directly on a workspace sized for stem width `ws_ch` (≥ the net's), every buffer poisoned with NaN
/// first: crop b through object `objs[b]`'s decoder. Head outputs per crop.
fn poisoned_forward(net: &QueryNet, ws_ch: usize, res: usize, inputs: &[Vec<f32>], objs: &[usize]) -> Vec<Vec<f32>> {
    let ctx = ctx();
    let n = inputs.len();
    let ws = Workspace::new(ctx, res, n, ws_ch).expect("workspace");
    ws.fill(ctx, f32::NAN).expect("poison");
    ws.input.write(ctx, 0, &inputs.concat()).expect("inputs");
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    net.record_encoder(ctx, &mut enc, ConvKernel::Tiled, &ws, n).expect("encoder");
    for (b, &o) in objs.iter().enumerate() {
        net.record_decoder(ctx, &mut enc, ConvKernel::Tiled, &ws, o, b, 1).expect("decoder");
    }
    ctx.submit([enc.finish()]);
    let out = ws.out.read(ctx).expect("read");
    out.chunks_exact(13 * res * res).map(|c| c.to_vec()).collect()
}

#[test]
fn query_net_matches_reference_at_every_width() {
    let ctx = ctx();
    let seed = common::seed("query_net_matches_reference_at_every_width");
    let mut rng = CounterRng::new(seed, [3, 0, 0]);
    // Members of every width below 1 in one ensemble, SIREN hidden 64 and 256, He-init and perturbed BN.
    let specs = [(0.5, 64, true), (0.25, 256, false), (0.25, 64, true), (0.125, 64, false), (0.125, 256, true)];
    let members: Vec<MemberWeights> =
        specs.iter().enumerate().map(|(i, &(w, h, p))| member(seed, i as u32, shape(w, h), p)).collect();
    let objs = [1usize, 0];
    let reference = |m: &MemberWeights, res: usize, inputs: &[Vec<f32>]| -> Vec<Vec<f64>> {
        inputs
            .iter()
            .zip(objs)
            .map(|(x, o)| act_to_head(&cpu::query_net(m, o, &Act::from_f32(3, res, res, x))))
            .collect()
    };
    let inputs_at = |rng: &mut CounterRng, res: usize| -> Vec<Vec<f32>> {
        (0..2).map(|_| rand_vec(rng, 3 * res * res, 2.0)).collect()
    };
    let (x32, x64) = (inputs_at(&mut rng, 32), inputs_at(&mut rng, 64));
    // Each member alone, on a poisoned workspace of the widest member's width (32: w = 1/2); at 64² (layer4 at
    // 2×2), except w = 1/2 at 32² to keep the test short.
    for (i, m) in members.iter().enumerate() {
        let (res, inputs) = if specs[i].0 > 0.25 { (32, &x32) } else { (64, &x64) };
        let net = QueryNet::upload(ctx, m, &format!("w{i}")).expect("upload");
        assert_eq!(net.shape, m.net_shape());
        let out = poisoned_forward(&net, 32, res, inputs, &objs);
        let want = reference(m, res, inputs);
        for b in 0..2 {
            let e = rel_l2(&out[b], &want[b]);
            eprintln!("member {i} {:?} at {res}² crop {b}: rel L2 {e:.2e}", specs[i]);
            assert!(e <= TOL, "member {i} {:?} crop {b}: rel L2 {e}", specs[i]);
        }
    }
    // A workspace narrower than the net is refused.
    let wide = QueryNet::upload(ctx, &members[0], "w").expect("upload");
    let narrow = Workspace::new(ctx, 32, 1, 16).expect("workspace");
    let mut enc = ctx.device.create_command_encoder(&Default::default());
    let e = wide.record_encoder(ctx, &mut enc, ConvKernel::Tiled, &narrow, 1).expect_err("overrun accepted");
    assert!(e.to_string().contains("stem channels"), "{e}");
    // The mixed-width ensemble through Ensemble::forward (crops regrouped by object), at 32².
    let (res, inputs) = (32, &x32);
    let want: Vec<_> = members.iter().map(|m| reference(m, res, inputs)).collect();
    let ens = Ensemble::new(ctx, &members).expect("ensemble");
    let crops: Vec<Crop> = inputs.iter().zip(objs).map(|(x, object)| Crop { object, input: x }).collect();
    let out = ens.forward(ctx, &crops).expect("forward").read(ctx).expect("read");
    for (i, per) in out.iter().enumerate() {
        for (b, o) in per.iter().enumerate() {
            let got = [o.mask_logits.clone(), o.query.clone()].concat();
            let e = rel_l2(&got, &want[i][b]);
            assert!(e <= TOL, "ensemble member {i} crop {b}: rel L2 {e}");
        }
    }
    // Keys of every member (SIREN hidden 64 and 256 side by side).
    let pts = rand_vec(&mut rng, 3 * 100, 0.9);
    for (i, k) in ens.keys(ctx, 1, &pts).expect("keys").iter().enumerate() {
        let e = rel_l2(&k.read(ctx).expect("read"), &cpu::siren(&members[i].sirens[1], &pts));
        assert!(e <= TOL, "ensemble member {i} keys: rel L2 {e}");
    }
    // The workspace follows the widest member; its size is linear in the width (input and heads aside).
    let est = ens.memory_estimate(ctx, res, 2).expect("estimate");
    assert_eq!(est.workspace_bytes_per_crop, Workspace::bytes_per_crop(res, 32));
    let fixed = 4 * 16 * (res * res) as u64; // input (3) + head (13) channels at full resolution
    let per = |b: usize| Workspace::bytes_per_crop(res, b) - fixed;
    assert_eq!((per(64), per(32), per(16)), (8 * per(8), 4 * per(8), 2 * per(8)));
    assert_eq!(ens.member_shape(4), Some(shape(0.125, 256)));
    // FLOPs: the mean over members; w = 1/2 costs about 4× w = 1/4 (the 3-channel stem and 13-channel head aside).
    let f: Vec<u64> = (0..5).map(|i| ens.member_flops_per_crop(i, res)).collect();
    assert_eq!(ens.flops_per_crop(res), f.iter().sum::<u64>() / 5);
    assert!((3.5..4.0).contains(&(f[0] as f64 / f[1] as f64)), "{f:?}");
}

#[test]
fn query_net_at_full_width_and_small_siren_matches_reference() {
    // w = 1 with SIREN hidden 64 at 32² (about 0.6 GFLOP), perturbed BN, poisoned workspace, object 1's decoder.
    let ctx = ctx();
    let seed = common::seed("query_net_at_full_width_and_small_siren_matches_reference");
    let m = member(seed, 0, shape(1.0, 64), true);
    let res = 32;
    let mut rng = CounterRng::new(seed, [4, 0, 0]);
    let inputs = vec![rand_vec(&mut rng, 3 * res * res, 2.0)];
    let objs = [1usize];
    let net = QueryNet::upload(ctx, &m, "full").expect("upload");
    let out = poisoned_forward(&net, 64, res, &inputs, &objs);
    for (b, (x, &o)) in inputs.iter().zip(&objs).enumerate() {
        let want = act_to_head(&cpu::query_net(&m, o, &Act::from_f32(3, res, res, x)));
        let e = rel_l2(&out[b], &want);
        assert!(e <= TOL, "w = 1, crop {b}: rel L2 {e}");
    }
}

#[test]
fn key_net_matches_reference_at_every_hidden_width() {
    let ctx = ctx();
    let seed = common::seed("key_net_matches_reference_at_every_hidden_width");
    let mut rng = CounterRng::new(seed, [5, 0, 0]);
    let n = 300; // above one tile of 64 points
    let pts = rand_vec(&mut rng, 3 * n, 0.9);
    // 5 is below the 12-D output (the scratch buffers follow the widest layer).
    for h in [5usize, 64, 256] {
        let m = init::init_member_with(seed, h as u32, 1, shape(0.125, h));
        let key = KeyNet::upload(ctx, &m.sirens[0], "siren").expect("upload");
        assert_eq!((key.hidden(), key.macs_per_point()), (h, (3 * h + 2 * h * h + 12 * h) as u64));
        let out = GpuBuffer::filled(ctx, "keys", n * 12, f32::NAN).expect("out");
        key.keys_into(ctx, ConvKernel::Tiled, &pts, &out).expect("keys");
        let got = out.read(ctx).expect("read");
        let e = rel_l2(&got, &cpu::siren(&m.sirens[0], &pts));
        assert!(e <= TOL, "hidden {h}: keys vs f64 reference: rel L2 {e}");
        // The naive kernel too.
        let naive = key.keys(ctx, ConvKernel::Naive, &pts).expect("naive").read(ctx).expect("read");
        assert!(rel_l2(&naive, &cpu::siren(&m.sirens[0], &pts)) <= TOL, "hidden {h}: naive kernel");
    }
    // A wrong output length and an inconsistent SIREN are errors, not wrong keys.
    let m = init::init_member_with(seed, 0, 1, shape(0.125, 64));
    let key = KeyNet::upload(ctx, &m.sirens[0], "siren").expect("upload");
    let short = GpuBuffer::filled(ctx, "short", 12, f32::NAN).expect("out");
    assert!(key.keys_into(ctx, ConvKernel::Tiled, &pts, &short).is_err());
    let mut bad = m.sirens[0].clone();
    bad.layers[2].in_f = 32;
    let e = KeyNet::upload(ctx, &bad, "bad siren").err().expect("inconsistent SIREN accepted").to_string();
    assert!(e.contains("bad siren.net.2"), "{e}");
}
