//! The pooling kernel (pool.wgsl) against its f64 reference `correspondence::downsample`, on seeded outputs with
//! poisoned cells: several items of different crop sides and scales in one batch, blocks at offsets of one shared
//! outputs buffer, as the engine uploads them; and the batch's checks of bad items.

use crate::common;
use crate::gpu_shared::ctx;
use posemble::correspondence::pool::pack_outputs;
use posemble::correspondence::{
    downsample, GpuBatch, NetOutput, PooledItem, SelectMode, SurfaceInput, SurfaceSet, EMB_DIM,
};
use posemble::gpu::{launch, GpuBuffer};
use posemble::rng::CounterRng;
use posemble::Intrinsics;

fn outputs(rng: &mut CounterRng, res: usize) -> (Vec<f32>, Vec<f32>) {
    let q: Vec<f32> = (0..res * res * EMB_DIM).map(|_| (rng.next_normal() * 2.0) as f32).collect();
    // Logits over a wide range, some large enough that log σ needs the log1p care.
    let l: Vec<f32> = (0..res * res).map(|_| (rng.next_normal() * 8.0) as f32).collect();
    (q, l)
}

fn surfaces(m: usize) -> SurfaceSet {
    let pts: Vec<[f32; 3]> = (0..m).map(|i| [i as f32, 0.0, 1.0]).collect();
    let keys = vec![0.5f32; m * EMB_DIM];
    SurfaceSet::new(ctx(), &[SurfaceInput { points_mm: &pts, normals: &pts, keys: vec![&keys, &keys] }])
        .expect("surfaces")
}

fn item(member: usize, out_off: usize, res_px: usize, scale: usize, k: Intrinsics) -> PooledItem {
    PooledItem {
        object: 0,
        member,
        out_off,
        res_px,
        scale,
        k_crop: k,
        diameter_mm: 100.0,
        n_hyp: 0,
        rng_key: [0; 4],
        mode: SelectMode::FourthPoint,
        alpha: 1.5,
        dist_2d_min: 0.1,
    }
}

#[test]
fn pooling_kernel_matches_the_f64_reference() {
    let mut rng = CounterRng::new(common::seed("pool_gpu"), [0; 3]);
    let k = Intrinsics::new(300.0, 310.0, 31.5, 30.0).expect("K");
    // (res, scale): SurfEmb's 3×3 on a side that is not a multiple of 3, the engine's 1×1 per-pixel cells, and 2×2.
    let cases = [(64usize, 3usize), (20, 1), (35, 2)];
    let outs: Vec<(Vec<f32>, Vec<f32>)> = cases.iter().map(|&(r, _)| outputs(&mut rng, r)).collect();
    let nets: Vec<NetOutput> =
        cases.iter().zip(&outs).map(|(&(r, _), (q, l))| NetOutput { res_px: r, queries: q, mask_logits: l }).collect();
    let (data, offsets) = pack_outputs(&nets, |i| format!("output {i}")).expect("pack");
    let buf = GpuBuffer::from_slice(ctx(), "pool test outputs", &data).expect("upload");
    let surf = surfaces(10);
    let items: Vec<PooledItem> =
        cases.iter().zip(&offsets).enumerate().map(|(i, (&(r, s), &o))| item(i % 2, o, r, s, k)).collect();
    let mut enc = launch::encoder(ctx(), "pool test");
    let batch = GpuBatch::pooled(ctx(), &mut enc, &surf, &buf, &items).expect("batch");
    launch::submit(ctx(), "pool test", enc).expect("submit");
    let cells = batch.cells.read(ctx()).expect("read");
    for (i, (net, &(_, scale))) in nets.iter().zip(&cases).enumerate() {
        let reference = downsample(net, &k, scale).expect("reference");
        let got = &cells[batch.cell_range(i)];
        assert_eq!(got.len(), reference.cells.len(), "item {i} cells");
        for (c, (g, r)) in got.iter().zip(&reference.cells).enumerate() {
            // f32 sums of at most 9 terms: a few ulps of the largest term.
            for d in 0..EMB_DIM {
                let tol = 2e-6 * (1.0 + r.q[d].abs());
                assert!((g.q[d] - r.q[d]).abs() <= tol, "item {i} cell {c} q[{d}]: {} vs {}", g.q[d], r.q[d]);
            }
            for (name, gv, rv) in [("L+", g.l_plus, r.l_plus), ("L-", g.l_minus, r.l_minus), ("P", g.p_mask, r.p_mask)]
            {
                let tol = 2e-6 * (1.0 + rv.abs());
                assert!((gv - rv).abs() <= tol, "item {i} cell {c} {name}: {gv} vs {rv}");
            }
        }
        // The grid intrinsics the kernels read are the reference's.
        let rec = batch.item_records[i];
        assert_eq!(
            rec.k,
            [reference.k_s.fx as f32, reference.k_s.fy as f32, reference.k_s.cx as f32, reference.k_s.cy as f32]
        );
        assert_eq!(rec.side as usize, reference.side);
    }
    // Scale 1 copies each query exactly (the refinement's log-partition images rely on it).
    let got = &cells[batch.cell_range(1)];
    for (p, c) in got.iter().enumerate() {
        assert_eq!(&c.q[..], &outs[1].0[p * EMB_DIM..(p + 1) * EMB_DIM], "pixel {p}");
    }
}

#[test]
fn pooled_batch_rejects_bad_items() {
    let k = Intrinsics::new(300.0, 300.0, 31.5, 31.5).expect("K");
    let buf = GpuBuffer::from_slice(ctx(), "pool bad outputs", &vec![0.0f32; 13 * 32 * 32]).expect("upload");
    let surf = surfaces(4);
    let mut enc = launch::encoder(ctx(), "pool bad");
    let cases: [(PooledItem, &str); 4] = [
        (item(0, 1, 32, 3, k), "output block"),
        (item(2, 0, 32, 3, k), "member"),
        (item(0, 0, 32, 0, k), "scale"),
        (PooledItem { object: 1, ..item(0, 0, 32, 3, k) }, "object"),
    ];
    for (it, field) in cases {
        let e = GpuBatch::pooled(ctx(), &mut enc, &surf, &buf, &[it]).err().expect("rejected").to_string();
        assert!(e.contains(field), "{field}: {e}");
    }
    let ok = GpuBatch::pooled(ctx(), &mut enc, &surf, &buf, &[item(1, 0, 32, 3, k)]);
    assert!(ok.is_ok(), "{:?}", ok.err());
}
