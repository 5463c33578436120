//! SurfEmb's training data pipeline (src/train/): the crop M, K_crop and AABB against hand values, warpAffine
//! against OpenCV 4.5.5 and an f64 bilinear ([`geometry`]); the object-coordinate render against an f64 ray-cast
//! through K_crop⁻¹ and reprojected through K_crop, positives and negatives ([`targets`]); here: the instance
//! filters on a synthetic train_pbr set, the PBR K shift, whole items (deterministic, hooks), malformed data.

mod geometry;
mod targets;

use crate::common;
use crate::gpu_shared::{ctx, renderer};
use nalgebra::{Matrix3, Vector3};
use posemble::io::bop::{self, CameraEntry, GtEntry, GtInfo, Mask};
use posemble::io::models::ModelSet;
use posemble::render::{RenderItem, RenderOptions};
use posemble::rng::CounterRng;
use posemble::synth::{synthesize, SynthConfig, SynthSplit};
use posemble::train::crop::{warp_affine, Interpolation, TrainCropConfig};
use posemble::train::dataset::{DatasetConfig, TrainDataset};
use posemble::train::targets::{ItemConfig, ItemKey, ItemMaker, TrainObjects};
use posemble::{Intrinsics, Pose};

fn tless_like() -> ModelSet {
    ModelSet::load(common::asset("models/tless_like")).expect("shipped parts")
}

/// A mask with the pixels of x in x0..=x1, y in y0..=y1 set.
fn bar_mask(w: u32, h: u32, x0: u32, x1: u32, y0: u32, y1: u32) -> Mask {
    let data = (0..w * h).map(|i| (x0..=x1).contains(&(i % w)) && (y0..=y1).contains(&(i / w))).collect();
    Mask::new(w, h, data).expect("mask")
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + b.abs())
}

/// Every entry of `got` within `tol` (relative to 1 + |want|) of `want`.
fn assert_rows_close(got: &[[f64; 3]], want: &[[f64; 3]], tol: f64, what: &str) {
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        for (j, (a, b)) in g.iter().zip(w).enumerate() {
            assert!(close(*a, *b, tol), "{what}[{i}][{j}] = {a} vs {b}");
        }
    }
}

// ------------------------------------------------------------------------------------------------------------
// Dataset and items

/// A tiny synthetic train_pbr set (1 scene, 3 images at 320×240), written once per test binary.
fn tiny_train_pbr() -> &'static (std::path::PathBuf, SynthConfig, posemble::synth::SynthSummary) {
    static D: std::sync::OnceLock<(std::path::PathBuf, SynthConfig, posemble::synth::SynthSummary)> =
        std::sync::OnceLock::new();
    D.get_or_init(|| {
        let out = common::tmp_dir("train_data_pbr");
        let mut cfg =
            SynthConfig { split: SynthSplit::TrainPbr, scenes: 1, images_per_scene: 3, seed: 4, ..Default::default() };
        cfg.scene.width = 320;
        cfg.scene.height = 240;
        cfg.scene.k = Intrinsics::new(286.2, 286.8, 162.4, 120.8).expect("K");
        cfg.scene.objects_per_image = (4, 5);
        let summary = synthesize(ctx(), renderer(), &tless_like(), &cfg, &out, |_, _| {}).expect("synth");
        (out, cfg, summary)
    })
}

#[test]
fn synth_train_pbr_split_and_the_instance_filters() {
    let (out, cfg, summary) = tiny_train_pbr();
    assert!(out.join("train_pbr/000001/mask_visib").is_dir() && !out.join("test").exists());
    assert!(!out.join("test_targets_bop19.json").exists(), "a training split has no targets");
    let scene = out.join("train_pbr/000001");
    let info = bop::read_scene_gt_info(scene.join("scene_gt_info.json")).expect("gt info");
    let cams = bop::read_scene_camera(scene.join("scene_camera.json")).expect("cameras");
    // PBR convention: the file's K is the rendering K + ½ px on cx, cy.
    for c in cams.values() {
        assert!((c.k.cx - (cfg.scene.k.cx + 0.5)).abs() < 1e-12 && (c.k.cy - (cfg.scene.k.cy + 0.5)).abs() < 1e-12);
    }
    let all: Vec<&GtInfo> = info.values().flatten().collect();
    let passing = all.iter().filter(|i| i.visib_fract >= 0.1 && i.px_count_visib >= 1024).count();
    let low_visib = all.iter().filter(|i| i.visib_fract < 0.1).count();
    eprintln!("synth train_pbr: {} instances, {passing} pass SurfEmb's filters", all.len());
    assert_eq!(summary.train_filter_passing as usize, passing);
    assert!(passing >= all.len() / 2, "most instances pass at 320×240: {passing} of {}", all.len());

    let models = tless_like();
    let ds = TrainDataset::open(out, &models, &DatasetConfig::default()).expect("dataset");
    let s = &ds.summary;
    assert_eq!((s.scenes, s.images, s.gt_instances, s.kept), (1, 3, all.len(), passing));
    assert_eq!(s.skipped_visib_fract, low_visib);
    assert_eq!(s.kept + s.skipped_visib_fract + s.skipped_px_count, all.len());
    assert_eq!(s.skipped_no_model + s.skipped_missing_mask + s.skipped_missing_rgb + s.skipped_behind_camera, 0);
    // Order (scene, image, gt); the PBR shift gives back the rendering K; object index = sorted id position.
    let keys: Vec<(u32, u32, usize)> =
        ds.instances.iter().map(|i| (ds.image_of(i).scene_id, ds.image_of(i).im_id, i.gt_id)).collect();
    let mut sorted = keys.clone();
    sorted.sort_unstable();
    assert_eq!(keys, sorted);
    for i in &ds.instances {
        assert_eq!(ds.image_of(i).k, cfg.scene.k);
        assert_eq!(models.models[i.obj_index].id, i.obj_id);
    }
    // Hold-out: min(200, ⌊n/10⌋), disjoint, covering.
    assert_eq!(ds.val.len(), (passing / 10).min(200));
    assert_eq!(ds.train.len() + ds.val.len(), passing);
    assert!(ds.val.iter().all(|v| !ds.train.contains(v)));
    let order = ds.epoch_order(3, 0);
    assert_ne!(order, ds.epoch_order(3, 1));
    let mut o = order.clone();
    o.sort_unstable();
    assert_eq!(o, ds.train);
    // Filters are options: with both off every instance is kept; stricter thresholds keep fewer.
    let loose = DatasetConfig { min_visib_fract: 0.0, min_px_count_visib: 0, ..Default::default() };
    assert_eq!(TrainDataset::open(out, &models, &loose).expect("dataset").summary.kept, all.len());
    let strict = DatasetConfig { min_px_count_visib: 3000, ..Default::default() };
    let n_strict = all.iter().filter(|i| i.visib_fract >= 0.1 && i.px_count_visib >= 3000).count();
    assert_eq!(TrainDataset::open(out, &models, &strict).expect("dataset").summary.kept, n_strict);
}

#[test]
fn pbr_k_shift_round_trips_to_the_rendered_silhouette() {
    let (out, _, _) = tiny_train_pbr();
    let models = tless_like();
    let objects = TrainObjects::new(ctx(), &models).expect("objects");
    let ds = TrainDataset::open(out, &models, &DatasetConfig::default()).expect("dataset");
    let inst = &ds.instances[0];
    let img = ds.image_of(inst);
    let item =
        RenderItem { mesh: &objects.objects[inst.obj_index].mesh, pose: inst.pose, instance_id: 1, albedo: [1.0; 3] };
    let r = renderer().render(ctx(), &[item], &img.k, 320, 240, &RenderOptions::default()).expect("render");
    let written = bop::read_mask(bop::mask_path(&img.scene_dir, img.im_id, inst.gt_id, false)).expect("mask/");
    let differ = written.data.iter().zip(r.visible_mask(1)).filter(|(a, b)| **a != *b).count();
    assert!(differ <= 3, "{differ} px differ between mask/ and a render at the dataset's (shifted) K");
    // Without the shift the K is ½ px off and the silhouettes disagree along the whole outline.
    let raw =
        TrainDataset::open(out, &models, &DatasetConfig { pbr_k_shift: false, ..Default::default() }).expect("ds");
    let k_raw = raw.image_of(&raw.instances[0]).k;
    assert!((k_raw.cx - img.k.cx - 0.5).abs() < 1e-12);
    let item =
        RenderItem { mesh: &objects.objects[inst.obj_index].mesh, pose: inst.pose, instance_id: 1, albedo: [1.0; 3] };
    let r = renderer().render(ctx(), &[item], &k_raw, 320, 240, &RenderOptions::default()).expect("render");
    let differ_raw = written.data.iter().zip(r.visible_mask(1)).filter(|(a, b)| **a != *b).count();
    assert!(differ_raw > 20, "unshifted K: only {differ_raw} px differ");
}

#[test]
fn training_items_are_whole_deterministic_and_call_the_hooks() {
    let (out, _, _) = tiny_train_pbr();
    let models = tless_like();
    let objects = TrainObjects::new(ctx(), &models).expect("objects");
    let ds = TrainDataset::open(out, &models, &DatasetConfig::default()).expect("dataset");
    let cfg = ItemConfig { crop: TrainCropConfig { res_px: 64, ..Default::default() }, n_pos: 256, n_neg: 300 };
    let maker = ItemMaker { ctx: ctx(), renderer: renderer(), objects: &objects, cfg };
    let key = ItemKey { seed: common::seed("train_items"), step: 2, item: 1 };
    let mut regions = Vec::new();
    let mut posts = 0;
    let mut pre = |img: &mut image::RgbImage, r: [u32; 4], _: &mut CounterRng| {
        assert!(r[2] <= img.width() && r[3] <= img.height() && r[0] < r[2] && r[1] < r[3]);
        regions.push(r);
    };
    let mut post = |img: &mut image::RgbImage, _: &mut CounterRng| {
        assert_eq!(img.dimensions(), (64, 64));
        posts += 1;
    };
    let a = maker.make(&ds, 0, key, &mut pre, &mut post).expect("item");
    assert_eq!((regions.len(), posts), (1, 1));
    assert_eq!(regions[0], a.crop.aabb_clipped(320, 240));
    assert_eq!((a.rgb_crop.dimensions(), a.obj_coord.len()), ((64, 64), 64 * 64));
    assert_eq!((a.positives.len(), a.negatives.len()), (256, 300));
    assert!(a.positives.iter().all(|&[y, x]| a.obj_coord[(y * 64 + x) as usize][3] == 1.0));
    assert_eq!(a.k_crop, a.crop.k_crop);
    assert_eq!((a.obj_index, a.obj_id), (ds.instances[0].obj_index, ds.instances[0].obj_id));
    assert_eq!(a.input_chw().len(), 3 * 64 * 64);
    // The warped visible mask lies (up to its outline) inside the amodal render.
    let mask = bop::read_mask(ds.mask_visib_path(&ds.instances[0])).expect("mask");
    let as_rgb = image::RgbImage::from_fn(320, 240, |x, y| image::Rgb([255 * mask.get(x, y) as u8; 3]));
    let warped = warp_affine(&as_rgb, &a.crop.m, 64, 64, Interpolation::Nearest);
    let vis: Vec<usize> = (0..64 * 64).filter(|&i| warped.as_raw()[3 * i] > 0).collect();
    let outside = vis.iter().filter(|&&i| a.obj_coord[i][3] == 0.0).count();
    assert!(
        !vis.is_empty() && outside * 20 <= vis.len(),
        "{outside} of {} visible px outside the amodal mask",
        vis.len()
    );
    // Same key → bit-identical item; another item index → other draws.
    let b = maker.make(&ds, 0, key, &mut |_, _, _| {}, &mut |_, _| {}).expect("item");
    assert_eq!(
        (a.rgb_crop.as_raw(), &a.positives, &a.negatives, a.crop),
        (b.rgb_crop.as_raw(), &b.positives, &b.negatives, b.crop)
    );
    assert_eq!(a.obj_coord, b.obj_coord);
    let c = maker.make(&ds, 0, ItemKey { item: 2, ..key }, &mut |_, _, _| {}, &mut |_, _| {}).expect("item");
    assert_ne!(a.crop.draw, c.crop.draw);
    assert_ne!(a.negatives, c.negatives);
    assert!(maker.make(&ds, ds.instances.len(), key, &mut |_, _, _| {}, &mut |_, _| {}).is_err());
}

// ------------------------------------------------------------------------------------------------------------
// Malformed data

/// A hand-made train_pbr scene: one 80×60 image with four GT instances — 0: obj 1, fine (1500 px); 1: obj 2, its
/// mask_visib file missing; 2: obj 3, no visible pixel (info 0 px, visib 0; its mask file empty); 3: obj 99, no
/// model. `gt_text` replaces scene_gt.json when given.
fn malformed_scene(name: &str, gt_text: Option<&str>) -> std::path::PathBuf {
    let root = common::tmp_dir(name);
    let dir = root.join("train_pbr/000000");
    for sub in ["rgb", "mask_visib"] {
        std::fs::create_dir_all(dir.join(sub)).expect("mkdir");
    }
    let k = Intrinsics::new(100.0, 100.0, 40.0, 30.0).expect("K");
    let cams = [(0, CameraEntry { k, depth_scale: 1.0, w2c: None, view_level: None })].into_iter().collect();
    bop::write_scene_camera(dir.join("scene_camera.json"), &cams).expect("camera");
    let pose = Pose::new(Matrix3::identity(), Vector3::new(0.0, 0.0, 400.0));
    let gt = [(0, [1, 2, 3, 99].iter().map(|&obj_id| GtEntry { obj_id, pose }).collect())].into_iter().collect();
    bop::write_scene_gt(dir.join("scene_gt.json"), &gt).expect("gt");
    if let Some(t) = gt_text {
        std::fs::write(dir.join("scene_gt.json"), t).expect("write gt");
    }
    let info = |px: u64, f: f64| GtInfo {
        bbox_obj: [0, 0, 10, 10],
        bbox_visib: [0, 0, 10, 10],
        px_count_all: 1500,
        px_count_valid: 1500,
        px_count_visib: px,
        visib_fract: f,
    };
    let infos = [(0, vec![info(1500, 1.0), info(1500, 1.0), info(0, 0.0), info(1500, 1.0)])].into_iter().collect();
    bop::write_scene_gt_info(dir.join("scene_gt_info.json"), &infos).expect("info");
    bop::write_rgb_png(dir.join("rgb/000000.png"), &image::RgbImage::from_pixel(80, 60, image::Rgb([90, 120, 150])))
        .expect("rgb");
    bop::write_mask_png(bop::mask_path(&dir, 0, 0, true), &bar_mask(80, 60, 10, 59, 15, 44)).expect("mask 0");
    bop::write_mask_png(bop::mask_path(&dir, 0, 2, true), &Mask::empty(80, 60)).expect("mask 2");
    bop::write_mask_png(bop::mask_path(&dir, 0, 3, true), &bar_mask(80, 60, 10, 59, 15, 44)).expect("mask 3");
    root
}

#[test]
fn malformed_training_data_gives_counted_skips_or_clear_errors() {
    let models = tless_like();
    let root = malformed_scene("train_malformed", None);
    let ds = TrainDataset::open(&root, &models, &DatasetConfig::default()).expect("dataset");
    let s = &ds.summary;
    assert_eq!(
        (s.gt_instances, s.kept, s.skipped_missing_mask, s.skipped_visib_fract, s.skipped_no_model),
        (4, 1, 1, 1, 1)
    );
    assert!(
        s.missing_examples[0].ends_with("train_pbr/000000/mask_visib/000000_000001.png"),
        "{:?}",
        s.missing_examples
    );
    assert_eq!(ds.instances[0].gt_id, 0);

    // With the filters off, the instance without visible pixels is kept and building its item is an error
    // naming its (empty) mask file.
    let loose = DatasetConfig { min_visib_fract: 0.0, min_px_count_visib: 0, ..Default::default() };
    let ds = TrainDataset::open(&root, &models, &loose).expect("dataset");
    assert_eq!(ds.summary.kept, 2);
    let objects = TrainObjects::new(ctx(), &models).expect("objects");
    let maker = ItemMaker { ctx: ctx(), renderer: renderer(), objects: &objects, cfg: ItemConfig::default() };
    let key = ItemKey { seed: 1, step: 0, item: 0 };
    let err = maker.make(&ds, 1, key, &mut |_, _, _| {}, &mut |_, _| {}).expect_err("empty mask").to_string();
    assert!(err.contains("000000_000002.png") && err.contains("no visible pixels"), "{err}");

    // A mask of the wrong size names the file.
    let dir = root.join("train_pbr/000000");
    bop::write_mask_png(bop::mask_path(&dir, 0, 0, true), &bar_mask(40, 30, 1, 20, 1, 20)).expect("mask");
    let err = maker.make(&ds, 0, key, &mut |_, _, _| {}, &mut |_, _| {}).expect_err("size").to_string();
    assert!(err.contains("000000_000000.png") && err.contains("40×30"), "{err}");

    // A NaN (not JSON) or an overflowing number in a pose: an error naming scene_gt.json.
    for bad in ["NaN", "1e999"] {
        let text = format!(
            "{{\"0\": [{{\"cam_R_m2c\": [1, 0, 0, 0, 1, 0, 0, 0, 1], \"cam_t_m2c\": [0, 0, {bad}], \"obj_id\": 1}}, \
             {{\"cam_R_m2c\": [1, 0, 0, 0, 1, 0, 0, 0, 1], \"cam_t_m2c\": [0, 0, 400], \"obj_id\": 2}}, \
             {{\"cam_R_m2c\": [1, 0, 0, 0, 1, 0, 0, 0, 1], \"cam_t_m2c\": [0, 0, 400], \"obj_id\": 3}}, \
             {{\"cam_R_m2c\": [1, 0, 0, 0, 1, 0, 0, 0, 1], \"cam_t_m2c\": [0, 0, 400], \"obj_id\": 99}}]}}"
        );
        let root = malformed_scene(&format!("train_nan_{}", bad.len()), Some(&text));
        let err = TrainDataset::open(&root, &models, &DatasetConfig::default()).expect_err(bad).to_string();
        assert!(err.contains("scene_gt.json"), "{bad}: {err}");
        eprintln!("{bad}: {err}");
    }
    // A non-rotation names the image, GT index and field.
    let text = "{\"0\": [{\"cam_R_m2c\": [1, 0, 0, 0, 1, 0, 0, 0, 2], \"cam_t_m2c\": [0, 0, 400], \"obj_id\": 1}]}";
    let root = malformed_scene("train_bad_r", Some(text));
    let err = TrainDataset::open(&root, &models, &DatasetConfig::default()).expect_err("R").to_string();
    assert!(err.contains("scene_gt.json") && err.contains("gt 0") && err.contains("cam_R_m2c"), "{err}");
}
