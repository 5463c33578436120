//! Synthetic BOP scenes: the written dataset reads back, its GT info agrees with BOP's definitions and with an
//! independent ray-cast of the written GT poses, the same seed gives identical files, bad config is an error.

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use posemble::io::bop::{self, BopDataset};
use posemble::io::models::ModelSet;
use posemble::render::cpu::raycast;
use posemble::synth::{synthesize, SynthConfig};
use posemble::Intrinsics;
use std::path::Path;

fn small_config(seed: u64) -> SynthConfig {
    let mut cfg = SynthConfig { scenes: 1, images_per_scene: 2, seed, ..Default::default() };
    cfg.scene.width = 160;
    cfg.scene.height = 120;
    cfg.scene.k = Intrinsics::new(143.1, 143.4, 81.2, 60.3).expect("K");
    cfg.scene.objects_per_image = (3, 4);
    cfg
}

fn tless_like() -> ModelSet {
    ModelSet::load(common::asset("models/tless_like")).expect("shipped parts")
}

fn files_under(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for e in std::fs::read_dir(dir).expect("read dir") {
        let p = e.expect("entry").path();
        if p.is_dir() {
            files_under(&p, out);
        } else {
            out.push(p);
        }
    }
}

#[test]
fn synthetic_dataset_reads_back_and_obeys_bop_definitions() {
    let seed = common::seed("synth_reads_back");
    let out = common::tmp_dir("synth_reads_back");
    let models = tless_like();
    let cfg = small_config(seed);
    let mut calls = 0;
    let summary = synthesize(ctx(), renderer(), &models, &cfg, &out, |_, _| calls += 1).expect("synth");
    assert_eq!((summary.images, calls), (2, 2));
    let ds = BopDataset::open(&out, "test").expect("dataset reads back");
    assert_eq!(ds.scene_ids, vec![1]);
    let scene = ds.scene(1).expect("scene");
    let (gt, info) = scene.gt_and_info().expect("gt + info");
    let targets = ds.targets.clone().expect("targets");
    let (w, h) = (160usize, 120usize);
    for im_id in scene.image_ids() {
        let cam = scene.camera(im_id).expect("camera");
        assert_eq!(cam.k, cfg.scene.k);
        let depth = scene.read_depth_mm(im_id).expect("depth");
        assert_eq!(depth.size_px(), (160, 120));
        assert!(depth.depth_mm.iter().all(|&d| d > 0.0), "every pixel measured (objects or the back wall)");
        let gts = &gt[&im_id];
        assert!((3..=4).contains(&gts.len()));
        // Independent check: ray-cast the written GT poses in f64 and compare with the written depth and masks.
        let meshes: Vec<_> = gts.iter().map(|g| &models.get(g.obj_id).expect("model").mesh).collect();
        let items: Vec<_> = gts.iter().enumerate().map(|(i, g)| (meshes[i], g.pose, i as u32 + 1)).collect();
        let cast = raycast(&items, &cam.k, 160, 120);
        let mut depth_err = 0.0f32;
        for i in 0..w * h {
            if cast.instance[i] != 0 {
                depth_err = depth_err.max((cast.depth_mm[i] - depth.depth_mm[i]).abs());
            }
        }
        // depth_scale 0.1: quantisation ≤ 0.05 mm, plus f32 rasterisation; edge pixels may pick the neighbour.
        let mut per_target = std::collections::BTreeMap::<u32, u32>::new();
        for (gt_id, (g, gi)) in gts.iter().zip(&info[&im_id]).enumerate() {
            let mask = scene.read_mask(im_id, gt_id, false).expect("mask");
            let visib = scene.read_mask(im_id, gt_id, true).expect("mask_visib");
            assert_eq!(visib.count_px(), gi.px_count_visib, "px_count_visib is the mask_visib count");
            assert!(mask.count_px() <= gi.px_count_all, "the silhouette may extend past the image");
            assert!(visib.data.iter().zip(&mask.data).all(|(v, m)| !v || *m), "mask_visib ⊆ mask");
            assert_eq!(gi.px_count_valid, mask.count_px(), "every silhouette pixel has depth");
            let vf = gi.px_count_visib as f64 / gi.px_count_all as f64;
            assert!((gi.visib_fract - vf).abs() < 1e-12 && gi.visib_fract <= 1.0);
            // The ray-caster's visible pixels of this instance lie in mask_visib (δ = 15 mm only adds pixels).
            let own = (0..w * h).filter(|&i| cast.instance[i] == gt_id as u32 + 1).count();
            let missed = (0..w * h).filter(|&i| cast.instance[i] == gt_id as u32 + 1 && !visib.data[i]).count();
            assert!(missed <= 2 + own / 50, "gt {gt_id}: {missed} of {own} ray-cast visible pixels not in mask_visib");
            // bbox_visib from the mask, as calc_2d_bbox.
            let xs: Vec<usize> = (0..w * h).filter(|&i| visib.data[i]).map(|i| i % w).collect();
            let ys: Vec<usize> = (0..w * h).filter(|&i| visib.data[i]).map(|i| i / w).collect();
            if let (Some(x0), Some(x1), Some(y0), Some(y1)) =
                (xs.iter().min(), xs.iter().max(), ys.iter().min(), ys.iter().max())
            {
                assert_eq!(gi.bbox_visib, [*x0 as i32, *y0 as i32, (x1 - x0) as i32, (y1 - y0) as i32]);
            } else {
                assert_eq!(gi.bbox_visib, [-1; 4]);
            }
            // BOP's calc_gt_info canvas: the object alone at 3W × 3H with the principal point moved by (W, H).
            let big_k = Intrinsics { cx: cam.k.cx + w as f64, cy: cam.k.cy + h as f64, ..cam.k };
            let gm = posemble::render::GpuMesh::new(ctx(), meshes[gt_id], "alone").expect("upload");
            let item = posemble::render::RenderItem { mesh: &gm, pose: g.pose, instance_id: 1, albedo: [1.0; 3] };
            let big = renderer()
                .render(ctx(), &[item], &big_k, 3 * w as u32, 3 * h as u32, &Default::default())
                .expect("3x render");
            let diff = big.count(1).abs_diff(gi.px_count_all);
            assert!(diff <= 2, "gt {gt_id}: px_count_all {} vs the 3× canvas's {}", gi.px_count_all, big.count(1));
            if gi.visib_fract >= 0.1 {
                *per_target.entry(g.obj_id).or_default() += 1;
            }
        }
        let written: Vec<_> = targets.iter().filter(|t| t.im_id == im_id).map(|t| (t.obj_id, t.inst_count)).collect();
        assert_eq!(written, per_target.into_iter().collect::<Vec<_>>(), "targets = instances with visib ≥ 0.1");
        assert!(depth_err < 0.2 || scene_has_edge_only_errors(&cast, &depth.depth_mm, w), "depth error {depth_err}");
    }
    assert!(out.join("models/models_info.json").exists() && out.join("camera.json").exists());
}

/// Large depth differences are allowed only where the ray-cast instance changes within one pixel (edges).
fn scene_has_edge_only_errors(cast: &posemble::render::RenderOutput, depth: &[f32], w: usize) -> bool {
    let h = depth.len() / w;
    (0..w * h).all(|i| {
        if cast.instance[i] == 0 || (cast.depth_mm[i] - depth[i]).abs() < 0.2 {
            return true;
        }
        let (x, y) = (i % w, i / w);
        let id = cast.instance[i];
        [(x.wrapping_sub(1), y), (x + 1, y), (x, y.wrapping_sub(1)), (x, y + 1)]
            .iter()
            .any(|&(a, b)| a >= w || b >= h || cast.instance[b * w + a] != id)
    })
}

#[test]
fn same_seed_gives_identical_files() {
    let seed = common::seed("synth_same_seed");
    let (a, b, c) = (common::tmp_dir("synth_seed_a"), common::tmp_dir("synth_seed_b"), common::tmp_dir("synth_seed_c"));
    let models = tless_like();
    let mut cfg = small_config(seed);
    cfg.images_per_scene = 1;
    synthesize(ctx(), renderer(), &models, &cfg, &a, |_, _| {}).expect("a");
    synthesize(ctx(), renderer(), &models, &cfg, &b, |_, _| {}).expect("b");
    cfg.seed = seed ^ 1;
    synthesize(ctx(), renderer(), &models, &cfg, &c, |_, _| {}).expect("c");
    let (mut fa, mut fb) = (Vec::new(), Vec::new());
    files_under(&a, &mut fa);
    files_under(&b, &mut fb);
    fa.sort();
    fb.sort();
    assert_eq!(fa.len(), fb.len());
    for (x, y) in fa.iter().zip(&fb) {
        assert_eq!(x.strip_prefix(&a).ok(), y.strip_prefix(&b).ok());
        assert!(std::fs::read(x).ok() == std::fs::read(y).ok(), "{} differs between runs", x.display());
    }
    let gt_a = std::fs::read(a.join("test/000001/scene_gt.json")).expect("gt a");
    let gt_c = std::fs::read(c.join("test/000001/scene_gt.json")).expect("gt c");
    assert_ne!(gt_a, gt_c, "another seed gives another scene");
}

#[test]
fn bad_synth_config_is_an_error() {
    let models = tless_like();
    let out = common::tmp_dir("synth_bad_config");
    let mut cfg = small_config(1);
    cfg.scenes = 0;
    assert!(synthesize(ctx(), renderer(), &models, &cfg, &out, |_, _| {}).is_err());
    let mut cfg = small_config(1);
    cfg.scene.objects_per_image = (4, 2);
    let e = synthesize(ctx(), renderer(), &models, &cfg, &out, |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("objects per image"), "{e}");
    let mut cfg = small_config(1);
    cfg.depth_scale = 0.0;
    assert!(synthesize(ctx(), renderer(), &models, &cfg, &out, |_, _| {}).is_err());
    // Counts past the library's bounds (their product also overflows u32) are refused before any work.
    let mut cfg = small_config(1);
    (cfg.scenes, cfg.images_per_scene) = (u32::MAX, u32::MAX);
    let e = synthesize(ctx(), renderer(), &models, &cfg, &out, |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("at most 1000 scenes"), "{e}");
    (cfg.scenes, cfg.images_per_scene) = (20, 10_000);
    let e = synthesize(ctx(), renderer(), &models, &cfg, &out, |_, _| {}).unwrap_err();
    assert!(e.to_string().contains("100000 images in all"), "{e}");
    let _ = bop::read_targets(out.join("test_targets_bop19.json")); // no targets are written on error
}

#[test]
fn shipped_models_have_bops_diameters() {
    // BOP's published diameters (models_info.json of LM and YCB-V), to the 3 decimals BOP writes.
    for (path, d_bop) in [
        ("models/lmo/obj_000005.ply", 201.404),
        ("models/ycbv/obj_000001.ply", 172.063),
        ("models/ycbv/obj_000002.ply", 269.573),
    ] {
        let mesh = posemble::io::models::load_mesh(common::asset(path)).expect("model");
        let d = mesh.diameter_mm().expect("diameter");
        assert!((d - d_bop).abs() < 5e-4, "{path}: {d} vs BOP {d_bop}");
    }
    for dir in ["models/lmo", "models/ycbv", "models/tless_like"] {
        let set = ModelSet::load(common::asset(dir)).expect("models dir loads");
        for m in &set.models {
            let d = m.mesh.diameter_mm().expect("diameter");
            assert!(
                (d - m.info.diameter_mm).abs() < 5e-4,
                "{dir} obj {}: {d} vs models_info {}",
                m.id,
                m.info.diameter_mm
            );
        }
    }
}
