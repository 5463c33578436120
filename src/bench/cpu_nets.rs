//! The CPU side of `posemble bench`: this CPU's SGEMM rate measured through burn-flex (the library the CPU
//! backend runs on, so the floor is what that library's GEMM reaches here, not a datasheet peak), and the CPU
//! backend's rows ([`crate::nets::cpu_backend::CpuEnsemble`]) set against it: floor = counted FLOPs / SGEMM rate.
//! The issue-13 goal row times the 10-member forward of one 224² crop at w = 1 against 3× that floor.
//!
//! FLOPs are counted from the member's own tensors ([`query_net_flops`], [`key_flops_per_point`]): 2 per
//! multiply-add of every convolution (or linear layer); BatchNorm, ReLU, pooling, upsampling and sines are not
//! counted, as on the WGSL side ([`crate::nets::Ensemble::flops_per_crop`], which gives the same numbers).

use crate::nets::burn_net::to_vec;
use crate::nets::cpu_backend::CpuEnsemble;
use crate::nets::weights::{Conv, MemberWeights, SirenWeights};
use crate::nets::Crop;
use crate::rng::CounterRng;
use crate::{Error, Result};
use burn::tensor::{Device, Tensor, TensorData};
use std::time::Instant;

/// The goal: the 10-member forward of one 224² crop at w = 1 within this many times the SGEMM floor.
pub const GOAL_RATIO: f64 = 3.0;

/// The SGEMM rate of this CPU through burn-flex.
#[derive(Clone, Copy, Debug, serde::Serialize)]
pub struct SgemmPeak {
    /// Matrix side (n×n by n×n, f32).
    pub n: usize,
    /// Timed repetitions (after one warm-up).
    pub reps: usize,
    /// Best repetition, seconds.
    pub best_s: f64,
    /// 2n³ / best, GFLOP/s.
    pub gflops: f64,
    /// Threads available to burn's rayon pool.
    pub threads: usize,
}

/// The goal row: members × FLOPs per crop / SGEMM rate against the measured time.
#[derive(Clone, Debug, serde::Serialize)]
pub struct GoalRow {
    /// Members (10).
    pub members: usize,
    /// Crop side (224).
    pub res_px: usize,
    /// Width multiplier (1).
    pub width: f64,
    /// Counted FLOPs of all members on the crop.
    pub flops: f64,
    /// FLOPs / SGEMM rate, seconds.
    pub floor_s: f64,
    /// Every timed run, seconds (after a one-member warm-up).
    pub runs_s: Vec<f64>,
    /// The best run, seconds.
    pub seconds: f64,
    /// seconds / floor.
    pub ratio_to_floor: f64,
    /// ratio ≤ [`GOAL_RATIO`].
    pub met: bool,
}

/// The CPU backend's part of the report.
#[derive(Clone, Debug, serde::Serialize)]
pub struct CpuReport {
    /// The SGEMM rate every CPU floor divides by.
    pub sgemm: SgemmPeak,
    /// The goal row, when run.
    pub goal: Option<GoalRow>,
}

fn conv_macs(c: &Conv, s_in: usize) -> (u64, usize) {
    let s = (s_in + 2 * c.pad - c.k) / c.stride + 1;
    ((s * s * c.cout * c.cin * c.k * c.k) as u64, s)
}

/// FLOPs (2 per multiply-add) of one member's query net on one `res`² crop, through object 0's decoder and head
/// (every decoder of a member has the same widths). Counted from the member's tensors and strides.
pub fn query_net_flops(m: &MemberWeights, res: usize) -> u64 {
    let e = &m.encoder;
    let (mut macs, s0) = conv_macs(&e.conv1.conv, res);
    let mut s = (s0 + 2 - 3) / 2 + 1; // max-pool 3×3/2, padding 1
    for blk in e.layers.iter().flatten() {
        let (a, so) = conv_macs(&blk.conv1.conv, s);
        let (b, _) = conv_macs(&blk.conv2.conv, so);
        let d = blk.downsample.as_ref().map_or(0, |d| conv_macs(&d.conv, s).0);
        macs += a + b + d;
        s = so;
    }
    let Some(head) = m.heads.first() else { return 2 * macs };
    let d = &m.decoders[head.decoder];
    macs += conv_macs(&d.skip[4], res / 32).0;
    for (i, l) in [3usize, 2, 1, 0].into_iter().enumerate() {
        let s = res >> (l + 1);
        macs += conv_macs(&d.skip[l], s).0 + conv_macs(&d.up[i], s).0;
    }
    macs += conv_macs(&d.original_size, res).0 + conv_macs(&head.conv_last, res).0;
    2 * macs
}

/// FLOPs of one SIREN key per point (2 per multiply-add of its four linear layers).
pub fn key_flops_per_point(s: &SirenWeights) -> u64 {
    2 * s.layers.iter().map(|l| (l.in_f * l.out_f) as u64).sum::<u64>()
}

/// Best of `reps` (after one warm-up) f32 `n×n · n×n` products through burn-flex's `Tensor::matmul`; 2n³ FLOPs.
/// The first row of the product is read back inside the timing (burn-flex is eager; this also makes sure) and
/// checked against an f64 dot product, so a wrong or skipped product is an error, not a fast number.
pub fn measure_sgemm(n: usize, reps: usize) -> Result<SgemmPeak> {
    if n == 0 || reps == 0 {
        return Err(Error::invalid("sgemm bench", format!("n = {n}, reps = {reps}: both must be ≥ 1")));
    }
    let mut rng = CounterRng::new(0x5e_9e_11, [n as u32, 0, 0]);
    let a: Vec<f32> = (0..n * n).map(|_| rng.next_f32() * 2.0 - 1.0).collect();
    let b: Vec<f32> = (0..n * n).map(|_| rng.next_f32() * 2.0 - 1.0).collect();
    let dev = Device::flex();
    let ta = Tensor::<1>::from_data(TensorData::new(a.clone(), [n * n]), &dev).reshape([n, n]);
    let tb = Tensor::<1>::from_data(TensorData::new(b.clone(), [n * n]), &dev).reshape([n, n]);
    let run = || -> Result<Vec<f32>> { to_vec(&ta.clone().matmul(tb.clone()).narrow(0, 0, 1)) };
    run()?;
    let mut best = f64::INFINITY;
    let mut row = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        row = run()?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    let want: Vec<f64> = (0..n).map(|j| (0..n).map(|k| a[k] as f64 * b[k * n + j] as f64).sum()).collect();
    let err = crate::nets::cpu::rel_l2(&row, &want);
    if row.len() != n || err.is_nan() || err > 1e-4 {
        return Err(Error::invalid("sgemm bench", format!("burn-flex matmul row 0 off by rel L2 {err:e}")));
    }
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get());
    Ok(SgemmPeak { n, reps, best_s: best, gflops: 2.0 * (n as f64).powi(3) / best / 1e9, threads })
}

/// A fixed pseudo-image of side `res`, normalised as SurfEmb's inputs are (values in about ±2).
pub fn bench_input(res: usize) -> Vec<f32> {
    let mut rng = CounterRng::new(0xbe_4c, [res as u32, 0, 0]);
    (0..3 * res * res).map(|_| rng.next_f32() * 4.0 - 2.0).collect()
}

/// Seconds of the CPU backend's forward of `crops` through every member of `ens`: one untimed warm-up, then the
/// best of `reps`.
pub fn time_forward(ens: &CpuEnsemble, crops: &[Crop], reps: usize) -> Result<f64> {
    ens.forward(crops)?;
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        ens.forward(crops)?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    Ok(best)
}

/// Seconds of every member's keys of object 0 for `points` (n×3) on the CPU backend: warm-up, then best of `reps`.
pub fn time_keys(ens: &CpuEnsemble, points: &[f32], reps: usize) -> Result<f64> {
    let all = || -> Result<()> {
        for m in 0..ens.len() {
            ens.keys(m, 0, points)?;
        }
        Ok(())
    };
    all()?;
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        all()?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    Ok(best)
}

/// The goal row: `weights` (the goal's members) on one `res`² crop, `runs` timed forwards after a one-member
/// warm-up, against FLOPs / `sgemm`.
pub fn goal_row(weights: &[MemberWeights], res: usize, runs: usize, sgemm: &SgemmPeak) -> Result<GoalRow> {
    let first = weights.first().ok_or_else(|| Error::invalid("bench goal", "no members"))?;
    let input = bench_input(res);
    let crops = [Crop { object: 0, input: &input }];
    CpuEnsemble::new(std::slice::from_ref(first))?.forward(&crops)?;
    let ens = CpuEnsemble::new(weights)?;
    let mut runs_s = Vec::new();
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        ens.forward(&crops)?;
        runs_s.push(t.elapsed().as_secs_f64());
    }
    let seconds = runs_s.iter().copied().fold(f64::INFINITY, f64::min);
    let flops = weights.iter().map(|m| query_net_flops(m, res) as f64).sum::<f64>();
    let floor_s = flops / (sgemm.gflops * 1e9);
    let ratio = seconds / floor_s;
    Ok(GoalRow {
        members: weights.len(),
        res_px: res,
        width: first.width_multiplier(),
        flops,
        floor_s,
        runs_s,
        seconds,
        ratio_to_floor: ratio,
        met: ratio <= GOAL_RATIO,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nets::init::init_member_with;
    use crate::nets::weights::NetShape;

    #[test]
    fn flop_counts_match_hand_values() {
        // SurfEmb's widths at 224²: 28.9 GFLOP per crop (README, benches/README.md), 2.36 at 64²; keys
        // 2·(3·256 + 2·256² + 256·12) = 0.2683 MFLOP per point.
        let m = crate::nets::init::init_member(1, 0, 1);
        let f224 = query_net_flops(&m, 224) as f64 / 1e9;
        let f64_ = query_net_flops(&m, 64) as f64 / 1e9;
        assert!((f224 - 28.9).abs() < 0.05 && (f64_ - 2.36).abs() < 0.005, "{f224} {f64_}");
        assert_eq!(key_flops_per_point(&m.sirens[0]), 2 * (3 * 256 + 2 * 256 * 256 + 256 * 12));
        // conv1 alone by hand at 32²: 7×7×3 → 64 at 16² = 2·9 633 792 FLOP; the whole net is width-quadratic
        // apart from the 3-channel stem and the 13-channel head.
        let (c1, s) = conv_macs(&m.encoder.conv1.conv, 32);
        assert_eq!((c1, s), (16 * 16 * 64 * 3 * 49, 16));
        let eighth = init_member_with(1, 0, 1, NetShape::from_width(0.125, 64).expect("shape"));
        let r = query_net_flops(&m, 64) as f64 / query_net_flops(&eighth, 64) as f64;
        assert!((50.0..64.0).contains(&r), "w = 1 over w = 1/8: {r}");
    }

    #[test]
    fn sgemm_measures_a_correct_product() {
        let p = measure_sgemm(64, 2).expect("sgemm");
        assert!(p.gflops > 0.0 && p.best_s > 0.0 && p.threads >= 1 && (p.n, p.reps) == (64, 2));
        assert!(measure_sgemm(0, 1).is_err() && measure_sgemm(8, 0).is_err());
    }
}
