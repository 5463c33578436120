//! The CPU inference backend ([`CpuEnsemble`], burn-flex) against the WGSL networks ([`Ensemble`]) and the f64
//! reference ([`cpu::query_net`], [`cpu::siren`], [`cpu::rotation_average`]): relative L2 ≤ 1e-4 for the mask
//! logits and the queries (each on its own), the 4-rotation test-time ensemble and the keys, at every width
//! w ∈ {1, ½, ¼, ⅛} and SIREN hidden width 64 and 256, on He-init weights with perturbed BatchNorm statistics and on
//! "trained-like" weights (every tensor moved by seeded noise, so no symmetry of the initialisation hides a bug).
//! Crops of different objects in one call come back in order; the backend choice resolves as documented; an engine
//! run gives the same correspondence counts and poses on both backends; bad input is an error, not a panic.
//!
//! Sizes are chosen for lavapipe, where the WGSL nets run below 1 GFLOP/s: w = 1 and ½ at 32², w ≤ ¼ at 64².

use crate::{common, gpu_shared::ctx};
use posemble::engine::{Detection, Engine, EngineConfig, MemberSource};
use posemble::io::models::ModelSet;
use posemble::nets::cpu::{self, rel_l2, Act};
use posemble::nets::cpu_backend::{CpuEnsemble, CPU_CHUNK_CROPS};
use posemble::nets::weights::{BatchNorm, MemberWeights, NetShape, EMB_DIM};
use posemble::nets::{init, Crop, CropOutput, Ensemble, NetsBackend, Networks};
use posemble::rng::CounterRng;
use posemble::Intrinsics;
use std::path::Path;
use std::time::Instant;

const TOL: f64 = 1e-4;

fn shape(w: f64, h: usize) -> NetShape {
    NetShape::from_width(w, h).expect("allowed shape")
}

fn sym(rng: &mut CounterRng) -> f64 {
    rng.next_f64() * 2.0 - 1.0
}

fn rand_vec(rng: &mut CounterRng, n: usize, scale: f64) -> Vec<f32> {
    (0..n).map(|_| (sym(rng) * scale) as f32).collect()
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

/// How a test member's weights are made.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    /// He init (SIREN uniform), then non-trivial BatchNorm statistics in every encoder layer.
    BnPerturbed,
    /// Every tensor moved by seeded noise: weights scaled by 1 ± 25 % and shifted by ±25 % of their RMS, biases
    /// shifted, BatchNorm γ, β, mean and variance moved off 1, 0, 0, 1 (variance kept positive).
    Trained,
}

fn member(seed: u64, m: u32, w: f64, hidden: usize, kind: Kind) -> MemberWeights {
    let mut mw = init::init_member_with(seed, m, 2, shape(w, hidden));
    let mut rng = CounterRng::new(seed ^ 0x5eed, [m, 13, 0]);
    match kind {
        Kind::BnPerturbed => {
            perturb_bn(&mut mw.encoder.conv1.bn, &mut rng);
            for blk in mw.encoder.layers.iter_mut().flatten() {
                perturb_bn(&mut blk.conv1.bn, &mut rng);
                perturb_bn(&mut blk.conv2.bn, &mut rng);
                if let Some(d) = &mut blk.downsample {
                    perturb_bn(&mut d.bn, &mut rng);
                }
            }
            mw
        }
        Kind::Trained => {
            let mut sd = mw.to_state_dict();
            for (key, t) in sd.iter_mut() {
                let v = &mut t.data;
                if key.ends_with("running_var") {
                    v.iter_mut().for_each(|x| *x *= uniform(&mut rng, 0.5, 2.0));
                } else if key.ends_with("running_mean") {
                    v.iter_mut().for_each(|x| *x += uniform(&mut rng, -0.2, 0.2));
                } else if t.shape.len() == 1 {
                    // Biases and BatchNorm γ, β: γ around 1 ± 0.4, every other 1-D tensor shifted by ±0.1.
                    let is_gamma = key.ends_with(".weight");
                    v.iter_mut().for_each(|x| {
                        *x = if is_gamma { *x * uniform(&mut rng, 0.6, 1.4) } else { *x + uniform(&mut rng, -0.1, 0.1) }
                    });
                } else {
                    let rms = (v.iter().map(|&x| (x as f64).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
                    v.iter_mut().for_each(|x| {
                        *x = (*x as f64 * (1.0 + 0.25 * sym(&mut rng)) + 0.25 * rms * sym(&mut rng)) as f32
                    });
                }
            }
            MemberWeights::from_state_dict(&sd, Path::new("trained-like")).expect("perturbed state dict")
        }
    }
}

/// The reference's (13, H, W) as a head output: mask plane, then H×W×12 queries.
fn act_to_head(a: &Act) -> Vec<f64> {
    let p = a.h * a.w;
    let mut v: Vec<f64> = a.data[..p].to_vec();
    for px in 0..p {
        v.extend((0..EMB_DIM).map(|j| a.data[(1 + j) * p + px]));
    }
    v
}

fn reference(m: &MemberWeights, obj: usize, x: &[f32], res: usize) -> Vec<f64> {
    act_to_head(&cpu::query_net(m, obj, &Act::from_f32(3, res, res, x)))
}

/// Mask and query errors of `got` against the reference head output `want` (each on its own, so the 1/13 of the
/// values that are mask logits cannot hide in the queries' norm), asserted ≤ [`TOL`].
fn assert_head(got: &CropOutput, want: &[f64], what: &str) -> (f64, f64) {
    let p = got.mask_logits.len();
    assert_eq!(got.query.len(), EMB_DIM * p, "{what}: query length");
    assert_eq!(want.len(), (1 + EMB_DIM) * p, "{what}: reference length");
    let em = rel_l2(&got.mask_logits, &want[..p]);
    let eq = rel_l2(&got.query, &want[p..]);
    assert!(em <= TOL && eq <= TOL, "{what}: rel L2 mask {em:.2e}, queries {eq:.2e}");
    (em, eq)
}

fn as_f64(o: &CropOutput) -> Vec<f64> {
    o.mask_logits.iter().chain(&o.query).map(|&v| v as f64).collect()
}

/// One test case: `members` on crops of side `res` with objects `objs` (one random input each). Every member runs
/// on the CPU backend against the f64 reference; the members listed in `wgsl` also run on the WGSL networks (slow
/// on lavapipe: ≈ 0.05–0.4 GFLOP/s), which must agree with both.
struct Case<'a> {
    label: &'a str,
    members: &'a [MemberWeights],
    res: usize,
    objs: &'a [usize],
    wgsl: &'a [usize],
    seed: u64,
}

impl Case<'_> {
    fn inputs(&self, stream: u32) -> Vec<Vec<f32>> {
        let mut rng = CounterRng::new(self.seed, [self.res as u32, self.objs.len() as u32, stream]);
        self.objs.iter().map(|_| rand_vec(&mut rng, 3 * self.res * self.res, 2.0)).collect()
    }

    fn wgsl_members(&self) -> Vec<MemberWeights> {
        self.wgsl.iter().map(|&i| self.members[i].clone()).collect()
    }

    fn what(&self, i: usize, b: usize) -> String {
        let m = &self.members[i];
        let (w, h, o) = (m.width_multiplier(), m.siren_hidden(), self.objs[b]);
        format!("{} member {i} (w {w}, h {h}) crop {b} (object {o})", self.label)
    }

    /// Checks `cpu[i][b]` (every member) and `wgsl[j][b]` (member `self.wgsl[j]`) against `want[i][b]`, and the
    /// two backends against each other.
    fn compare(&self, what: &str, cpu: &[Vec<CropOutput>], wgsl: &[Vec<CropOutput>], want: &[Vec<Vec<f64>>]) {
        assert_eq!(cpu.len(), self.members.len(), "{what}: members");
        assert_eq!(wgsl.len(), self.wgsl.len(), "{what}: wgsl members");
        for (i, per) in cpu.iter().enumerate() {
            assert_eq!(per.len(), self.objs.len(), "{what}: crops of member {i}");
            for (b, out) in per.iter().enumerate() {
                let (em, eq) = assert_head(out, &want[i][b], &format!("{}, {what}: cpu vs f64", self.what(i, b)));
                eprintln!("{}, {what}: cpu vs f64: mask {em:.1e}, queries {eq:.1e}", self.what(i, b));
            }
        }
        for (j, &i) in self.wgsl.iter().enumerate() {
            for b in 0..self.objs.len() {
                let w = &wgsl[j][b];
                assert_head(w, &want[i][b], &format!("{}, {what}: wgsl vs f64", self.what(i, b)));
                let (em, eq) =
                    assert_head(&cpu[i][b], &as_f64(w), &format!("{}, {what}: cpu vs wgsl", self.what(i, b)));
                eprintln!("{}, {what}: cpu vs wgsl: mask {em:.1e}, queries {eq:.1e}", self.what(i, b));
            }
        }
    }

    /// The plain forward (crop order restored after the per-object grouping); returns the reference outputs.
    fn forward(&self) -> Vec<Vec<Vec<f64>>> {
        let t0 = Instant::now();
        let inputs = self.inputs(1);
        let crops: Vec<Crop> = inputs.iter().zip(self.objs).map(|(x, &object)| Crop { object, input: x }).collect();
        let want: Vec<Vec<Vec<f64>>> = self
            .members
            .iter()
            .map(|m| crops.iter().map(|c| reference(m, c.object, c.input, self.res)).collect())
            .collect();
        let cpu_ens = CpuEnsemble::new(self.members).expect("cpu ensemble");
        assert_eq!((cpu_ens.len(), cpu_ens.n_objects()), (self.members.len(), 2));
        for (i, m) in self.members.iter().enumerate() {
            assert_eq!(cpu_ens.member_shape(i), Some(m.net_shape()), "{}: member {i} shape", self.label);
        }
        let cpu = cpu_ens.forward(&crops).expect("cpu forward");
        let wgsl = if self.wgsl.is_empty() {
            Vec::new()
        } else {
            let ens = Ensemble::new(ctx(), &self.wgsl_members()).expect("wgsl ensemble");
            ens.forward(ctx(), &crops).expect("wgsl forward").read(ctx()).expect("read")
        };
        self.compare("forward", &cpu, &wgsl, &want);
        eprintln!(
            "{}: forward of {} crops at {}²: {:.1} s",
            self.label,
            crops.len(),
            self.res,
            t0.elapsed().as_secs_f64()
        );
        want
    }

    /// The 4-rotation ensemble. The reference: each rotation through the f64 net, as f32, rotated back and averaged
    /// by [`cpu::rotation_average`].
    fn rotation_ensemble(&self) {
        let t0 = Instant::now();
        let inputs = self.inputs(2);
        let crops: Vec<Crop> = inputs.iter().zip(self.objs).map(|(x, &object)| Crop { object, input: x }).collect();
        let res = self.res;
        let plain: Vec<Vec<Vec<f64>>> =
            self.members.iter().map(|m| crops.iter().map(|c| reference(m, c.object, c.input, res)).collect()).collect();
        let want: Vec<Vec<Vec<f64>>> = self
            .members
            .iter()
            .enumerate()
            .map(|(i, m)| {
                crops
                    .iter()
                    .enumerate()
                    .map(|(b, c)| {
                        let four: Vec<f32> = (0..4)
                            .flat_map(|k| {
                                let head = if k == 0 {
                                    plain[i][b].clone()
                                } else {
                                    reference(m, c.object, &cpu::rotate_chw(c.input, 3, res, k), res)
                                };
                                head.into_iter().map(|v| v as f32)
                            })
                            .collect();
                        cpu::rotation_average(&four, res)
                    })
                    .collect()
            })
            .collect();
        let cpu =
            CpuEnsemble::new(self.members).expect("cpu").forward_rotation_ensemble(&crops).expect("cpu rotations");
        let wgsl = if self.wgsl.is_empty() {
            Vec::new()
        } else {
            let ens = Ensemble::new(ctx(), &self.wgsl_members()).expect("wgsl ensemble");
            ens.forward_rotation_ensemble(ctx(), &crops).expect("wgsl rotations")
        };
        self.compare("rotation ensemble", &cpu, &wgsl, &want);
        // The ensemble is not the plain output (a skipped rotation step would look like one).
        for (i, per) in cpu.iter().enumerate() {
            for (b, out) in per.iter().enumerate() {
                let e = rel_l2(&out.query, &plain[i][b][res * res..]);
                assert!(e > 1e-3, "{}: the rotation ensemble equals the plain forward ({e:.1e})", self.what(i, b));
            }
        }
        eprintln!(
            "{}: rotation ensemble of {} crops ({} rotated inputs, chunks of {CPU_CHUNK_CROPS}) at {res}²: {:.1} s",
            self.label,
            crops.len(),
            4 * crops.len(),
            t0.elapsed().as_secs_f64()
        );
    }

    /// Keys of both objects for 100 points (more than one 64-point tile of the WGSL kernel), every member on both
    /// backends.
    fn keys(&self) {
        let mut rng = CounterRng::new(self.seed, [0, 0, 3]);
        let pts = rand_vec(&mut rng, 3 * 100, 0.9);
        let cpu_ens = CpuEnsemble::new(self.members).expect("cpu ensemble");
        let gpu_ens = Ensemble::new(ctx(), self.members).expect("wgsl ensemble");
        for obj in 0..2 {
            let gpu_keys = gpu_ens.keys(ctx(), obj, &pts).expect("wgsl keys");
            for (i, m) in self.members.iter().enumerate() {
                let want = cpu::siren(&m.sirens[obj], &pts);
                let got = cpu_ens.keys(i, obj, &pts).expect("cpu keys");
                let g = gpu_keys[i].read(ctx()).expect("read");
                let (ec, eg) = (rel_l2(&got, &want), rel_l2(&g, &want));
                let ecg = rel_l2(&got, &g.iter().map(|&v| v as f64).collect::<Vec<_>>());
                let what = format!("{} member {i} (h {}) keys of object {obj}", self.label, m.siren_hidden());
                assert!(
                    ec <= TOL && eg <= TOL && ecg <= TOL,
                    "{what}: cpu {ec:.1e}, wgsl {eg:.1e}, cpu vs wgsl {ecg:.1e}"
                );
                eprintln!("{what}: cpu vs f64 {ec:.1e}, cpu vs wgsl {ecg:.1e}");
            }
        }
    }
}

#[test]
fn cpu_backend_matches_wgsl_and_reference_at_full_and_half_width() {
    // w = 1 and ½ at 32² (≈ 0.6 and 0.15 GFLOP per crop), both weight kinds, SIREN hidden 64 and 256; on WGSL
    // (≈ 2–14 s per w = 1 member-crop on lavapipe) the trained-like member of each width. w = ½ with two objects in
    // one call; its rotation ensemble with one crop per member.
    let seed = common::seed("cpu_backend_matches_wgsl_and_reference_at_full_and_half_width");
    let full = [member(seed, 0, 1.0, 64, Kind::BnPerturbed), member(seed, 1, 1.0, 256, Kind::Trained)];
    let case = Case { label: "w=1", members: &full, res: 32, objs: &[1], wgsl: &[1], seed };
    case.forward();
    case.keys();
    let half = [member(seed, 2, 0.5, 256, Kind::BnPerturbed), member(seed, 3, 0.5, 64, Kind::Trained)];
    Case { label: "w=1/2", members: &half, res: 32, objs: &[1, 0], wgsl: &[1], seed }.forward();
    Case { label: "w=1/2", members: &half, res: 32, objs: &[0], wgsl: &[], seed }.rotation_ensemble();
}

#[test]
fn cpu_backend_matches_wgsl_and_reference_at_quarter_and_eighth_width() {
    // At 64² (layer4 at 2×2), three crops with objects [1, 1, 0]: the per-object grouping is a permutation that is
    // not its own inverse, so a crop put back at its grouped index shows. The rotation ensemble at 32² with the
    // same objects: 12 rotated inputs, more than one chunk of CPU_CHUNK_CROPS, a chunk boundary inside a group.
    // WGSL runs the w = ⅛ members.
    let seed = common::seed("cpu_backend_matches_wgsl_and_reference_at_quarter_and_eighth_width");
    let members = [
        member(seed, 0, 0.25, 64, Kind::BnPerturbed),
        member(seed, 1, 0.25, 256, Kind::Trained),
        member(seed, 2, 0.125, 256, Kind::BnPerturbed),
        member(seed, 3, 0.125, 64, Kind::Trained),
    ];
    const { assert!(4 * 3 > CPU_CHUNK_CROPS) };
    let at = |res| Case { label: "w<=1/4", members: &members, res, objs: &[1, 1, 0], wgsl: &[2, 3], seed };
    at(64).forward();
    at(32).rotation_ensemble();
    at(32).keys();
}

#[test]
fn trained_like_weights_move_every_tensor() {
    // The "trained" kind really leaves the initialisation everywhere (else the agreement tests would only cover
    // init-shaped weights).
    let seed = common::seed("trained_like_weights_move_every_tensor");
    let init = init::init_member_with(seed, 0, 2, shape(0.125, 64)).to_state_dict();
    let moved = member(seed, 0, 0.125, 64, Kind::Trained).to_state_dict();
    assert_eq!(init.keys().collect::<Vec<_>>(), moved.keys().collect::<Vec<_>>());
    for (k, t) in &init {
        let changed = t.data.iter().zip(&moved[k].data).filter(|(a, b)| a != b).count();
        assert!(changed * 10 >= t.data.len() * 9, "{k}: {changed} of {} values moved", t.data.len());
        if k.ends_with("running_var") {
            assert!(moved[k].data.iter().all(|&v| v > 0.0), "{k}: variance not positive");
        }
    }
}

#[test]
fn backend_choice_resolves_by_adapter() {
    let ctx = ctx();
    let info = ctx.adapter.get_info();
    let name = info.name.to_lowercase();
    // lavapipe reports itself as "llvmpipe (LLVM …)"; a CPU adapter type means the same.
    let cpu_adapter =
        name.contains("llvmpipe") || name.contains("lavapipe") || info.device_type == wgpu::DeviceType::Cpu;
    eprintln!("adapter {:?} ({:?}): auto → {:?}", info.name, info.device_type, NetsBackend::Auto.resolve(ctx));
    let auto = if cpu_adapter { NetsBackend::Cpu } else { NetsBackend::Wgsl };
    assert_eq!(NetsBackend::Auto.resolve(ctx), auto);
    assert_eq!(NetsBackend::Wgsl.resolve(ctx), NetsBackend::Wgsl);
    assert_eq!(NetsBackend::Cpu.resolve(ctx), NetsBackend::Cpu);
    assert_eq!(NetsBackend::default(), NetsBackend::Auto);
    for b in [NetsBackend::Auto, NetsBackend::Wgsl, NetsBackend::Cpu] {
        assert_eq!(NetsBackend::from_name(b.name()).expect("name"), b);
    }
    let e = NetsBackend::from_name("gpu").expect_err("unknown backend accepted").to_string();
    assert!(e.contains("--nets-backend") && e.contains("gpu"), "{e}");
    // Networks built for each choice are on the backend it resolves to.
    let seed = common::seed("backend_choice_resolves_by_adapter");
    let w = [member(seed, 0, 0.125, 64, Kind::BnPerturbed)];
    for (choice, want) in
        [(NetsBackend::Auto, auto), (NetsBackend::Wgsl, NetsBackend::Wgsl), (NetsBackend::Cpu, NetsBackend::Cpu)]
    {
        let n = Networks::new(ctx, &w, choice).expect("networks");
        assert_eq!((n.backend(), n.len(), n.n_objects(), n.is_empty()), (want, 1, 2, false), "{choice:?}");
    }
    // Loaded from a file onto the CPU: the same keys as the weights give.
    let dir = common::tmp_dir("nets_cpu_backend_load");
    let path = dir.join("m.safetensors");
    posemble::nets::weights::write_safetensors(&path, &w[0].to_state_dict(), Default::default()).expect("write");
    let mut n = Networks::load(ctx, &[&path], NetsBackend::Cpu).expect("load");
    assert_eq!(n.backend(), NetsBackend::Cpu);
    let pts = [0.1f32, -0.2, 0.3, 0.5, 0.0, -0.4];
    let k = n.object_keys(ctx, 1, &pts).expect("keys");
    assert!(rel_l2(&k[0], &cpu::siren(&w[0].sirens[1], &pts)) <= TOL);
    assert!(rel_l2(&n.member_keys(ctx, 0, 0, &pts).expect("keys"), &cpu::siren(&w[0].sirens[0], &pts)) <= TOL);
}

#[test]
fn cpu_backend_refuses_bad_input() {
    let seed = common::seed("cpu_backend_refuses_bad_input");
    let a = member(seed, 0, 0.125, 64, Kind::BnPerturbed);
    let ens = CpuEnsemble::new(std::slice::from_ref(&a)).expect("ensemble");
    // (Not expect_err: an accepted call would print every output value.)
    let err = |r: posemble::Result<Vec<Vec<CropOutput>>>| match r {
        Ok(out) => panic!("bad crops accepted: {} members × {} crops of outputs", out.len(), out[0].len()),
        Err(e) => e.to_string(),
    };
    // Crop sides not divisible by 32, a non-square input, crops of different sides, no crops.
    for side in [16usize, 48, 40] {
        let x = vec![0.1f32; 3 * side * side];
        let e = err(ens.forward(&[Crop { object: 0, input: &x }]));
        assert!(e.contains("crop 0") && e.contains("divisible by 32"), "{side}: {e}");
        assert!(ens.forward_rotation_ensemble(&[Crop { object: 0, input: &x }]).is_err());
    }
    let odd = vec![0.1f32; 3 * 32 * 32 + 1];
    assert!(err(ens.forward(&[Crop { object: 0, input: &odd }])).contains("crop 0"));
    let (x32, x64) = (vec![0.1f32; 3 * 32 * 32], vec![0.1f32; 3 * 64 * 64]);
    let e = err(ens.forward(&[Crop { object: 0, input: &x32 }, Crop { object: 0, input: &x64 }]));
    assert!(e.contains("crop 1"), "{e}");
    assert!(err(ens.forward(&[])).contains("crops"));
    // An object index out of range, in the forward, the rotation ensemble and the keys; a member out of range;
    // points that are not n×3.
    let e = err(ens.forward(&[Crop { object: 0, input: &x32 }, Crop { object: 2, input: &x32 }]));
    assert!(e.contains("object index") && e.contains('2'), "{e}");
    assert!(err(ens.forward_rotation_ensemble(&[Crop { object: 7, input: &x32 }])).contains("object index"));
    let pts = [0.1f32, 0.2, 0.3];
    assert!(ens.keys(0, 2, &pts).expect_err("object 2").to_string().contains("object index"));
    assert!(ens.keys(1, 0, &pts).expect_err("member 1").to_string().contains("member index"));
    assert!(ens.keys(0, 0, &pts[..2]).expect_err("2 floats").to_string().contains("n×3"));
    assert_eq!(ens.keys(0, 0, &[]).expect("no points"), Vec::<f32>::new());
    // Members with different object counts; no members.
    let b = init::init_member_with(seed, 1, 3, shape(0.125, 64));
    let e = CpuEnsemble::new(&[a.clone(), b.clone()]).err().expect("mixed object counts accepted").to_string();
    assert!(e.contains("member 1") && e.contains('3') && e.contains('2'), "{e}");
    assert!(CpuEnsemble::new(&[]).is_err());
    assert!(Networks::new(ctx(), &[a.clone(), b], NetsBackend::Cpu).is_err());
    // A member whose tensors do not form a network.
    let mut bad = a.clone();
    bad.decoders[1].up[2].cout = 48;
    assert!(CpuEnsemble::new(&[bad]).is_err());
    // Non-finite input is refused as the WGSL backend refuses it (not turned into NaN outputs).
    let mut nan = x32.clone();
    nan[100] = f32::NAN;
    let e = err(ens.forward(&[Crop { object: 0, input: &nan }]));
    assert!(e.contains("crop 0") && e.contains("non-finite"), "{e}");
}

/// An engine on `ensemble`, 32-px crops, 256 hypotheses, no refinement, with debug outputs.
fn small_engine<'a>(models: &ModelSet, ensemble: Networks, object_index: &[(u32, usize)], rot: bool) -> Engine<'a> {
    let mut c = EngineConfig::quick();
    c.crop.res_px = 32;
    c.surface_samples = 500;
    c.estimator.n_hyp = 256;
    c.estimator.refine = false;
    c.estimator.seed = 3;
    c.seed = 3;
    c.keep_debug = true;
    let source = MemberSource::Networks {
        ensemble,
        object_index: object_index.iter().copied().collect(),
        rotation_ensemble: rot,
    };
    Engine::new(ctx(), models, source, c).expect("engine")
}

#[test]
fn engine_gives_the_same_poses_on_both_backends() {
    // Two trained-like members of width ⅛ over two objects, two detections of different objects on a noise image,
    // plain and with the rotation ensemble. The backends differ only in f32 rounding (≈ 1e-6 relative), so every
    // discrete choice downstream (sampled cells and samples, P3P solutions, pruning, the best hypothesis) is the
    // same: the same counts, and the same poses (computed from the same 2D–3D points) to rounding; the scores
    // (sums over the query·key logits) agree to 1e-4 relative.
    let seed = common::seed("engine_gives_the_same_poses_on_both_backends");
    let ids = [1u32, 2];
    let models = ModelSet::load_ids(common::asset("models/tless_like"), &ids).expect("models");
    let w = [member(seed, 0, 0.125, 64, Kind::Trained), member(seed, 1, 0.125, 256, Kind::Trained)];
    let mut rng = CounterRng::new(seed, [0, 0, 0]);
    let rgb = image::RgbImage::from_fn(160, 120, |_, _| image::Rgb([0; 3].map(|_: u8| (rng.next_f64() * 255.0) as u8)));
    let k = Intrinsics::new(200.0, 200.0, 79.5, 59.5).expect("K");
    let det = |obj_id, bbox_xywh_px| Detection { obj_id, bbox_xywh_px, score: 1.0, gt_pose: None };
    let dets = [det(2, [20.0, 30.0, 50.0, 44.0]), det(1, [90.0, 20.0, 40.0, 60.0])];
    let index = [(1, 0), (2, 1)];
    let mut with_pose = 0;
    for rot in [false, true] {
        let wgsl = small_engine(&models, Ensemble::new(ctx(), &w).expect("wgsl").into(), &index, rot);
        let cpu = small_engine(&models, CpuEnsemble::new(&w).expect("cpu").into(), &index, rot);
        let (a, b) =
            (wgsl.estimate(&rgb, &k, &dets, None).expect("wgsl"), cpu.estimate(&rgb, &k, &dets, None).expect("cpu"));
        for (i, (da, db)) in a.detections.iter().zip(&b.detections).enumerate() {
            assert_eq!(da.members.len(), 2, "detection {i}: {:?}", da.reason);
            let (ga, gb) = (da.debug.as_ref().expect("debug"), db.debug.as_ref().expect("debug"));
            for m in 0..2 {
                // The network outputs the engine used.
                let to64 = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
                let eq = rel_l2(&gb.queries[m], &to64(&ga.queries[m]));
                let em = rel_l2(&gb.mask_logits[m], &to64(&ga.mask_logits[m]));
                assert!(eq <= TOL && em <= TOL, "rot {rot} det {i} member {m}: queries {eq:.1e}, mask {em:.1e}");
                let (ma, mb) = (&da.members[m], &db.members[m]);
                let c = |e: &posemble::hypotheses::estimator::MemberEstimate| {
                    (e.counts.sampled, e.counts.solved, e.counts.pruned, e.counts.scored)
                };
                assert_eq!(c(ma), c(mb), "rot {rot} det {i} member {m}: counts");
                assert_eq!(ma.reason, mb.reason);
                eprintln!("rot {rot} det {i} member {m}: counts {:?}, scores {} / {}", c(ma), ma.score, mb.score);
                match (ma.pose, mb.pose) {
                    (Some(pa), Some(pb)) => {
                        let dr = posemble::geometry::rotation::geodesic_angle_rad(&pa.r, &pb.r);
                        let dt = (pa.t_mm - pb.t_mm).norm();
                        assert!(
                            dr <= 1e-6 && dt <= 1e-4 * pa.t_mm.norm().max(1.0),
                            "rot {rot} det {i} member {m}: {dr} rad, {dt} mm"
                        );
                        assert!(
                            (ma.score - mb.score).abs() <= 1e-4 * ma.score.abs().max(1.0),
                            "scores {} vs {}",
                            ma.score,
                            mb.score
                        );
                        with_pose += 1;
                    }
                    (None, None) => {}
                    other => panic!("rot {rot} det {i} member {m}: one backend has a pose: {other:?}"),
                }
            }
        }
    }
    // Untrained members prune most hypotheses, but most member estimates still have a pose to compare.
    assert!(with_pose >= 6, "{with_pose} of 8 member estimates have a pose");
}

#[test]
fn bench_flop_counts_match_the_wgsl_counts() {
    // `posemble bench` counts the CPU rows' FLOPs from the weights (posemble::bench::cpu_nets); the WGSL rows from
    // the uploaded layers. Both must count the same network.
    let seed = common::seed("bench_flop_counts_match_the_wgsl_counts");
    let members = [init::init_member(seed, 0, 1), init::init_member_with(seed, 1, 1, shape(0.125, 64))];
    let ens = Ensemble::new(ctx(), &members).expect("wgsl ensemble");
    for (i, m) in members.iter().enumerate() {
        for res in [32, 64, 224] {
            let host = posemble::bench::cpu_nets::query_net_flops(m, res);
            assert_eq!(host, ens.member_flops_per_crop(i, res), "member {i} at {res}²");
        }
        assert_eq!(
            posemble::bench::cpu_nets::key_flops_per_point(&m.sirens[0]),
            2 * ens.keys[i][0].macs_per_point(),
            "member {i} keys"
        );
    }
}
