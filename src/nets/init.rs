//! New members with the paper's initialisation: query-net convolutions He (Kaiming) normal, std = √(2/fan_in)
//! with fan_in = cin·k·k (He et al. 2015, forward pass), biases zero, BatchNorm identity (γ 1, β 0, μ 0, σ² 1);
//! SIREN uniform (spec surfemb.md §2, surfemb-training.md §4): first layer W ~ U(±1/3), b ~ U(±1/√3); hidden and
//! final layers W ~ U(±√(6/h)/30), b ~ U(±1/√h) (PyTorch's default bias bound 1/√fan_in) for hidden width h
//! (SurfEmb: 256, so ±0.005103 and ±1/16). Any [`NetShape`] (width multiplier w, SIREN hidden width h):
//! [`init_member_with`]. Every tensor draws from its own `CounterRng` stream keyed by (seed, member, tensor index),
//! so the same seed gives bit-identical weights; the tensor order does not depend on the shape.

use super::weights::*;
use crate::rng::CounterRng;
use std::collections::BTreeMap;

/// Most members [`init_ensemble`] writes: deep ensembles use 5–10 members; 64 leaves room for studies of the
/// ensemble size while keeping the output bounded (each member is a file of 45 MB + 27 MB per object at w = 1).
pub const MAX_MEMBERS: usize = 64;
/// Most objects per member: BOP's largest dataset (HomebrewedDB) has 33 objects; at 64 a member holds 440 M
/// parameters (1.8 GB as float32).
pub const MAX_OBJECTS: usize = 64;

struct Draw {
    seed: u64,
    member: u32,
    tensor: u32,
}

impl Draw {
    fn stream(&mut self) -> CounterRng {
        self.tensor += 1;
        CounterRng::new(self.seed, [self.member, self.tensor, 0x1e17])
    }

    fn he(&mut self, cout: usize, cin: usize, k: usize, stride: usize) -> Conv {
        let std = (2.0 / (cin * k * k) as f64).sqrt();
        let mut r = self.stream();
        let w = (0..cout * cin * k * k).map(|_| (r.next_normal() * std) as f32).collect();
        Conv { cout, cin, k, stride, pad: k / 2, w, b: vec![0.0; cout] }
    }

    fn conv_bn(&mut self, cout: usize, cin: usize, k: usize, stride: usize) -> ConvBn {
        ConvBn {
            conv: self.he(cout, cin, k, stride),
            bn: BatchNorm {
                gamma: vec![1.0; cout],
                beta: vec![0.0; cout],
                mean: vec![0.0; cout],
                var: vec![1.0; cout],
            },
        }
    }

    fn uniform(&mut self, n: usize, bound: f64) -> Vec<f32> {
        let mut r = self.stream();
        (0..n).map(|_| ((2.0 * r.next_f64() - 1.0) * bound) as f32).collect()
    }

    fn linear(&mut self, out_f: usize, in_f: usize, wb: f64, bb: f64) -> Linear {
        Linear { out_f, in_f, w: self.uniform(out_f * in_f, wb), b: self.uniform(out_f, bb) }
    }
}

/// A member of SurfEmb's widths ([`NetShape::SURFEMB`]) for `n_objects` objects (one decoder and SIREN each),
/// member `member` of the ensemble seeded `seed`.
pub fn init_member(seed: u64, member: u32, n_objects: usize) -> MemberWeights {
    init_member_with(seed, member, n_objects, NetShape::SURFEMB)
}

/// A member of widths `shape` (width multiplier w, SIREN hidden width h; [`NetShape::new`] checks them) for
/// `n_objects` objects, member `member` of the ensemble seeded `seed`.
pub fn init_member_with(seed: u64, member: u32, n_objects: usize, shape: NetShape) -> MemberWeights {
    let mut d = Draw { seed, member, tensor: 0 };
    let b = shape.base_ch;
    let conv1 = d.conv_bn(b, 3, 7, 2);
    let mut cin = b;
    let layers = shape.layer_ch().map(|c| {
        let first = cin;
        cin = c;
        let s = if c == b { 1 } else { 2 };
        [
            BasicBlock {
                conv1: d.conv_bn(c, first, 3, s),
                conv2: d.conv_bn(c, c, 3, 1),
                downsample: (c != b).then(|| d.conv_bn(c, first, 1, 2)),
            },
            BasicBlock { conv1: d.conv_bn(c, c, 3, 1), conv2: d.conv_bn(c, c, 3, 1), downsample: None },
        ]
    });
    let encoder = EncoderWeights { conv1, layers };
    let mut decoders = Vec::new();
    let mut heads = Vec::new();
    let mut sirens = Vec::new();
    for o in 0..n_objects {
        let (oi, oo) = shape.original_size_ch();
        decoders.push(DecoderWeights {
            skip: shape.skip_ch().map(|c| d.he(c, c, 1, 1)),
            up: shape.up_ch().map(|(ci, co)| d.he(co, ci, 3, 1)),
            original_size: d.he(oo, oi, 3, 1),
        });
        heads.push(Head { decoder: o, conv_last: d.he(HEAD_CHANNELS, shape.head_cin(), 1, 1) });
        let h = shape.siren_hidden;
        let hidden_w = (6.0 / h as f64).sqrt() / SIREN_OMEGA as f64;
        let hidden_b = 1.0 / (h as f64).sqrt();
        sirens.push(SirenWeights {
            layers: [
                d.linear(h, 3, 1.0 / 3.0, 1.0 / 3f64.sqrt()),
                d.linear(h, h, hidden_w, hidden_b),
                d.linear(h, h, hidden_w, hidden_b),
                d.linear(EMB_DIM, h, hidden_w, hidden_b),
            ],
        });
    }
    MemberWeights { encoder, decoders, heads, sirens }
}

/// Writes `n_members` freshly initialised members of SurfEmb's widths as `DIR/member_{i:02}.safetensors`; returns
/// their paths. The same arguments give byte-identical files. `n_members` ≤ [`MAX_MEMBERS`], `n_objects` ≤
/// [`MAX_OBJECTS`], both ≥ 1. Other widths: [`init_ensemble_with`].
pub fn init_ensemble(
    dir: impl AsRef<std::path::Path>,
    n_members: usize,
    n_objects: usize,
    seed: u64,
) -> crate::Result<Vec<std::path::PathBuf>> {
    init_ensemble_with(dir, n_members, n_objects, seed, NetShape::SURFEMB)
}

/// [`init_ensemble`] with widths `shape` (checked). The metadata stays as [`init_ensemble`] writes it: the widths
/// are read back from the tensor shapes.
pub fn init_ensemble_with(
    dir: impl AsRef<std::path::Path>,
    n_members: usize,
    n_objects: usize,
    seed: u64,
    shape: NetShape,
) -> crate::Result<Vec<std::path::PathBuf>> {
    let dir = dir.as_ref();
    let shape = NetShape::new(shape.base_ch, shape.siren_hidden)?;
    if !(1..=MAX_MEMBERS).contains(&n_members) {
        return Err(crate::Error::invalid("members", format!("{n_members}: must be 1 to {MAX_MEMBERS} (MAX_MEMBERS)")));
    }
    if !(1..=MAX_OBJECTS).contains(&n_objects) {
        return Err(crate::Error::invalid("objects", format!("{n_objects}: must be 1 to {MAX_OBJECTS} (MAX_OBJECTS)")));
    }
    std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
    (0..n_members)
        .map(|m| {
            let w = init_member_with(seed, m as u32, n_objects, shape);
            let path = dir.join(format!("member_{m:02}.safetensors"));
            let meta = BTreeMap::from([
                ("format".to_string(), "posemble SurfEmb member".to_string()),
                ("seed".to_string(), seed.to_string()),
                ("member".to_string(), m.to_string()),
                ("n_objs".to_string(), n_objects.to_string()),
                ("init".to_string(), "He normal convs, identity BN, SIREN uniform".to_string()),
            ]);
            write_safetensors(&path, &w.to_state_dict(), meta)?;
            Ok(path)
        })
        .collect()
}
