//! Issue 15's device-resident paths against their references: the refinement objective over the estimator's own
//! buffers (bit-equal to the uploaded images, and to the f64 objective within f32 rounding), depth refinement's
//! pixel-weight kernel against its f64 reference, and batched key-net passes against one pass each.

use crate::common;
use crate::gpu_shared::ctx;
use nalgebra::{SVector, Vector3};
use posemble::correspondence::pool::pack_outputs;
use posemble::correspondence::NetOutput;
use posemble::gpu::{GpuBuffer, GpuContext};
use posemble::hypotheses::refine::depth_weights::{depth_weights, depth_weights_cpu};
use posemble::hypotheses::refine::gpu::{DeviceItem, GpuObjectives};
use posemble::hypotheses::refine::{Objective, RefineImages, RefineSurface};
use posemble::rng::CounterRng;
use posemble::Intrinsics;

/// One random refinement item: output block (mask logits, queries), log Z, surface, K and R0.
struct Item {
    res: usize,
    logits: Vec<f32>,
    queries: Vec<f32>,
    logz: Vec<f32>,
    surface: RefineSurface,
    k: Intrinsics,
    r0: nalgebra::Matrix3<f64>,
}

fn item(rng: &mut CounterRng, res: usize, n_pts: usize) -> Item {
    let px = res * res;
    let logits = (0..px).map(|_| (rng.next_normal() * 4.0) as f32).collect();
    let queries = (0..px * 12).map(|_| (rng.next_normal() * 2.0) as f32).collect();
    let logz = (0..px).map(|_| (10.0 + rng.next_normal() * 3.0) as f32).collect();
    let points_mm = (0..n_pts)
        .map(|_| Vector3::new(rng.next_f64() - 0.5, rng.next_f64() - 0.5, rng.next_f64() - 0.5) * 160.0)
        .collect();
    let keys = (0..n_pts * 12).map(|_| (rng.next_normal() * 2.5) as f32).collect();
    let f = res as f64 * 1.7;
    let k = Intrinsics::new(f, f, (res as f64 - 1.0) / 2.0 + 0.3, (res as f64 - 1.0) / 2.0 - 0.2).expect("K");
    let r0 = posemble::geometry::rotation::matrix_from_euler_xyz([rng.next_f64() * 6.0, rng.next_f64(), 0.4]);
    Item { res, logits, queries, logz, surface: RefineSurface { points_mm, keys }, k, r0 }
}

/// The items' outputs packed as the estimator packs them, and their log Z as `[logZ, NaN]` cells after `lead`
/// NaN cells (the kernel must read x only, at its own offset).
fn device_images(items: &[Item], lead: usize) -> (GpuBuffer<f32>, Vec<usize>, GpuBuffer<[f32; 2]>, Vec<usize>) {
    let nets: Vec<NetOutput> =
        items.iter().map(|i| NetOutput { res_px: i.res, queries: &i.queries, mask_logits: &i.logits }).collect();
    let (data, offs) = pack_outputs(&nets, |i| format!("item {i}")).expect("pack");
    let mut cells = vec![[f32::NAN; 2]; lead];
    let mut logz_offs = Vec::new();
    for it in items {
        logz_offs.push(cells.len());
        cells.extend(it.logz.iter().map(|&l| [l, f32::NAN]));
    }
    (
        GpuBuffer::from_slice(ctx(), "test outputs", &data).expect("outputs"),
        offs,
        GpuBuffer::from_slice(ctx(), "test log Z", &cells).expect("log Z"),
        logz_offs,
    )
}

#[test]
fn refine_objective_over_the_estimators_buffers_equals_the_uploaded_images() {
    let mut rng = CounterRng::new(common::seed("refine_on_device"), [0; 3]);
    let items: Vec<Item> = [(20, 2500), (13, 300), (31, 900)].iter().map(|&(r, n)| item(&mut rng, r, n)).collect();
    let (outputs, out_offs, logz, logz_offs) = device_images(&items, 5);
    let dev: Vec<DeviceItem> = items
        .iter()
        .zip(out_offs.iter().zip(&logz_offs))
        .map(|(it, (&o, &l))| DeviceItem {
            res_px: it.res,
            q_off: o + it.res * it.res,
            logz_off: l,
            surface: &it.surface,
            k: it.k,
            r0: it.r0,
        })
        .collect();
    let on_device = GpuObjectives::on_device(ctx(), &outputs, &logz, &dev).expect("bind");
    let objs: Vec<Objective> = items
        .iter()
        .map(|it| Objective {
            images: RefineImages { res_px: it.res, queries: &it.queries, logz: &it.logz },
            surface: &it.surface,
            k: it.k,
            r0: it.r0,
        })
        .collect();
    let uploaded = GpuObjectives::new(ctx(), &objs.iter().collect::<Vec<_>>()).expect("upload");
    let reqs: Vec<(usize, SVector<f64, 6>)> = (0..9)
        .map(|e| {
            let w = Vector3::new(rng.next_normal(), rng.next_normal(), rng.next_normal()) * 0.2;
            (e % 3, SVector::<f64, 6>::new(w.x, w.y, w.z, rng.next_normal() * 15.0, 4.0, 250.0 + e as f64 * 40.0))
        })
        .collect();
    let a = on_device.eval(ctx(), &reqs).expect("device eval");
    let b = uploaded.eval(ctx(), &reqs).expect("upload eval");
    for (e, ((ra, rb), (it, th))) in a.iter().zip(&b).zip(&reqs).enumerate() {
        let (ea, ga) = ra.as_ref().expect("device value");
        let (eb, gb) = rb.as_ref().expect("uploaded value");
        // The same kernel over the same numbers: bit-equal.
        assert_eq!(ea.to_bits(), eb.to_bits(), "evaluation {e}: E {ea} vs {eb}");
        assert!(ga.iter().zip(gb.iter()).all(|(x, y)| x.to_bits() == y.to_bits()), "evaluation {e}: ∇E differs");
        // And the f64 objective within f32 rounding (the bound of the uploaded path's own test).
        let (ce, _) = objs[*it].eval(th);
        assert!((ea - ce).abs() / ce.abs().max(1.0) < 1e-5, "evaluation {e}: {ea} vs f64 {ce}");
    }
    // One item with NaN queries (which the host packer would refuse, so patched in): its evaluations fail in
    // their slots, the others still give values.
    let nets: Vec<NetOutput> =
        items.iter().map(|i| NetOutput { res_px: i.res, queries: &i.queries, mask_logits: &i.logits }).collect();
    let (mut data, _) = pack_outputs(&nets, |i| format!("item {i}")).expect("pack");
    let q1 = out_offs[1] + items[1].res * items[1].res;
    data[q1..q1 + items[1].queries.len()].iter_mut().step_by(12).for_each(|q| *q = f32::NAN);
    let bad_outputs = GpuBuffer::from_slice(ctx(), "bad outputs", &data).expect("outputs");
    let g = GpuObjectives::on_device(ctx(), &bad_outputs, &logz, &dev).expect("bind");
    let got = g.eval(ctx(), &reqs[..3]).expect("eval");
    let ok: Vec<bool> = got.iter().map(|r| r.is_ok()).collect();
    assert_eq!(ok, [true, false, true], "only item 1's evaluation fails");
    // Bad offsets are errors naming the item.
    let mut far = DeviceItem { q_off: outputs.len(), ..dev_clone(&dev[0]) };
    let e = GpuObjectives::on_device(ctx(), &outputs, &logz, std::slice::from_ref(&far)).err().expect("outside");
    assert!(e.to_string().contains("item 0"), "{e}");
    far.q_off = 0;
    far.logz_off = logz.len();
    assert!(GpuObjectives::on_device(ctx(), &outputs, &logz, &[far]).is_err());
}

fn dev_clone<'a>(d: &DeviceItem<'a>) -> DeviceItem<'a> {
    DeviceItem { res_px: d.res_px, q_off: d.q_off, logz_off: d.logz_off, surface: d.surface, k: d.k, r0: d.r0 }
}

#[test]
fn depth_weight_kernel_matches_its_f64_reference() {
    let mut rng = CounterRng::new(common::seed("depth_weights"), [0; 3]);
    // Sides 7, 16 and 33 (partial and several 64-pixel tiles); logits up to ±30 (σ saturates both ways).
    let items: Vec<Item> = [7, 16, 33].iter().map(|&r| item(&mut rng, r, 1)).collect();
    let mut items = items;
    items[2].logits.iter_mut().step_by(5).for_each(|l| *l *= 8.0);
    let (outputs, offs, _, _) = device_images(&items, 0);
    let blocks: Vec<(usize, usize)> = items.iter().zip(&offs).map(|(it, &o)| (o, it.res)).collect();
    // The kernel's output buffer is NaN before the dispatch: an unwritten weight would fail below.
    let got = depth_weights(ctx(), &outputs, &blocks).expect("weights");
    let mut worst = 0.0f64;
    for (i, (it, w)) in items.iter().zip(&got).enumerate() {
        let net = NetOutput { res_px: it.res, queries: &it.queries, mask_logits: &it.logits };
        let want = depth_weights_cpu(&net).expect("reference");
        assert_eq!(w.len(), want.len());
        for (p, (&g, &r)) in w.iter().zip(&want).enumerate() {
            let d = (g as f64 - r).abs() / (1.0 + r.abs());
            worst = worst.max(d);
            // f32 sum of 12 squares, sqrt and exp: a few ulps.
            assert!(d < 2e-6, "item {i} pixel {p}: {g} vs f64 {r}");
        }
    }
    eprintln!("depth weights: max relative error {worst:.2e}");
    // A block past the end is an error, not a read out of bounds.
    let e = depth_weights(ctx(), &outputs, &[(outputs.len() - 10, 7)]).expect_err("outside");
    assert!(e.to_string().contains("depth weights item 0"), "{e}");
}

#[test]
fn batched_key_passes_equal_one_pass_each_in_one_submission_and_one_readback() {
    use posemble::nets::init::init_member_with;
    use posemble::nets::weights::NetShape;
    use posemble::nets::{Ensemble, KeyJob};
    let own = GpuContext::new().expect("GPU");
    let seed = common::seed("keys_many");
    // Two members with different SIREN widths over two objects (the shared scratch is sized for the wider).
    let shapes = [NetShape::from_width(0.125, 32).expect("shape"), NetShape::from_width(0.125, 64).expect("shape")];
    let w: Vec<_> = shapes.iter().enumerate().map(|(m, s)| init_member_with(seed, m as u32, 2, *s)).collect();
    let e = Ensemble::new(&own, &w).expect("ensemble");
    let mut rng = CounterRng::new(seed, [1, 0, 0]);
    let pts = |n: usize, rng: &mut CounterRng| (0..3 * n).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32).collect();
    let sets: Vec<(usize, usize, Vec<f32>)> =
        vec![(0, 0, pts(5, &mut rng)), (1, 1, pts(300, &mut rng)), (0, 1, Vec::new()), (1, 0, pts(2000, &mut rng))];
    let jobs: Vec<KeyJob> = sets.iter().map(|(m, o, p)| KeyJob { member: *m, object: *o, points: p }).collect();
    let before = own.counters();
    let got = e.keys_many(&own, &jobs).expect("batched keys");
    let c = own.counters().since(&before);
    assert_eq!((c.submissions, c.readbacks), (1, 1), "{c:?}");
    for (j, ((m, o, p), k)) in sets.iter().zip(&got).enumerate() {
        let one = e.keys(&own, *o, p).expect("keys")[*m].read(&own).expect("read");
        assert_eq!(k.len(), p.len() / 3 * 12, "job {j}");
        assert!(k.iter().zip(&one).all(|(a, b)| a.to_bits() == b.to_bits()), "job {j}: batched keys differ");
    }
    // An unknown member or object names the job.
    let bad = [KeyJob { member: 2, object: 0, points: &sets[0].2 }];
    let err = e.keys_many(&own, &bad).expect_err("bad member");
    assert!(err.to_string().contains("key job 0"), "{err}");
}
