//! New members with the paper's initialisation: query-net convolutions He (Kaiming) normal, std = √(2/fan_in)
//! with fan_in = cin·k·k (He et al. 2015, forward pass), biases zero, BatchNorm identity (γ 1, β 0, μ 0, σ² 1);
//! SIREN uniform (spec surfemb.md §2): first layer W ~ U(±1/3), b ~ U(±1/√3); hidden and final layers
//! W ~ U(±√(6/256)/30), b ~ U(±1/16). Every tensor draws from its own `CounterRng` stream keyed by
//! (seed, member, tensor index), so the same seed gives bit-identical weights.

use super::weights::*;
use crate::rng::CounterRng;
use std::collections::BTreeMap;

/// Most members [`init_ensemble`] writes: deep ensembles use 5–10 members; 64 leaves room for studies of the
/// ensemble size while keeping the output bounded (each member is a file of 45 MB + 27 MB per object).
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

/// A member for `n_objects` objects (one decoder and SIREN each), member `member` of the ensemble seeded `seed`.
pub fn init_member(seed: u64, member: u32, n_objects: usize) -> MemberWeights {
    let mut d = Draw { seed, member, tensor: 0 };
    let conv1 = d.conv_bn(64, 3, 7, 2);
    let mut cin = 64;
    let layers = LAYER_CH.map(|c| {
        let first = cin;
        cin = c;
        let s = if c == 64 { 1 } else { 2 };
        [
            BasicBlock {
                conv1: d.conv_bn(c, first, 3, s),
                conv2: d.conv_bn(c, c, 3, 1),
                downsample: (c != 64).then(|| d.conv_bn(c, first, 1, 2)),
            },
            BasicBlock { conv1: d.conv_bn(c, c, 3, 1), conv2: d.conv_bn(c, c, 3, 1), downsample: None },
        ]
    });
    let encoder = EncoderWeights { conv1, layers };
    let mut decoders = Vec::new();
    let mut heads = Vec::new();
    let mut sirens = Vec::new();
    for o in 0..n_objects {
        decoders.push(DecoderWeights {
            skip: SKIP_CH.map(|c| d.he(c, c, 1, 1)),
            up: UP_CH.map(|(ci, co)| d.he(co, ci, 3, 1)),
            original_size: d.he(64, 128, 3, 1),
        });
        heads.push(Head { decoder: o, conv_last: d.he(HEAD_CHANNELS, 64, 1, 1) });
        let hidden_w = (6.0 / SIREN_HIDDEN as f64).sqrt() / SIREN_OMEGA as f64;
        let hidden_b = 1.0 / (SIREN_HIDDEN as f64).sqrt();
        sirens.push(SirenWeights {
            layers: [
                d.linear(SIREN_HIDDEN, 3, 1.0 / 3.0, 1.0 / 3f64.sqrt()),
                d.linear(SIREN_HIDDEN, SIREN_HIDDEN, hidden_w, hidden_b),
                d.linear(SIREN_HIDDEN, SIREN_HIDDEN, hidden_w, hidden_b),
                d.linear(EMB_DIM, SIREN_HIDDEN, hidden_w, hidden_b),
            ],
        });
    }
    MemberWeights { encoder, decoders, heads, sirens }
}

/// Writes `n_members` freshly initialised members as `DIR/member_{i:02}.safetensors`; returns their paths. The same
/// arguments give byte-identical files. `n_members` ≤ [`MAX_MEMBERS`], `n_objects` ≤ [`MAX_OBJECTS`], both ≥ 1.
pub fn init_ensemble(
    dir: impl AsRef<std::path::Path>,
    n_members: usize,
    n_objects: usize,
    seed: u64,
) -> crate::Result<Vec<std::path::PathBuf>> {
    let dir = dir.as_ref();
    if !(1..=MAX_MEMBERS).contains(&n_members) {
        return Err(crate::Error::invalid("members", format!("{n_members}: must be 1 to {MAX_MEMBERS} (MAX_MEMBERS)")));
    }
    if !(1..=MAX_OBJECTS).contains(&n_objects) {
        return Err(crate::Error::invalid("objects", format!("{n_objects}: must be 1 to {MAX_OBJECTS} (MAX_OBJECTS)")));
    }
    std::fs::create_dir_all(dir).map_err(|e| crate::Error::io(dir, e))?;
    (0..n_members)
        .map(|m| {
            let w = init_member(seed, m as u32, n_objects);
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
