//! Estimator accuracy with the simulated query source on synthetic LM-O obj 5 scenes: tables of median rotation
//! and translation error and success rates over query noise σ × wrong-correspondence fraction
//! (`posemble::hypotheses::accuracy`), and the refinement's BFGS time per item with the GPU objective against the
//! f64 CPU objective on the same detections. `cargo bench --bench estimator_accuracy` runs the full grid
//! (8 detections, 300 hypotheses, m = 2 000: lavapipe-sized); `cargo test` runs one small setting so the bench cannot rot.

use posemble::gpu::GpuContext;
use posemble::hypotheses::accuracy::{accuracy_row, format_table, SyntheticScene};
use posemble::hypotheses::{EstimatorConfig, RefineBackend};
use posemble::render::Renderer;
use std::time::Instant;

fn main() {
    let full = std::env::args().any(|a| a == "--bench");
    let ctx = GpuContext::shared().expect("GPU");
    let renderer = Renderer::new(ctx).expect("renderer");
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/models/lmo/obj_000005.ply");
    let mesh = posemble::io::models::load_mesh(&path).expect("LM-O obj 5");
    let (n_det, n_hyp, n_samples) = if full { (8, 300, 2000) } else { (2, 100, 2000) };
    let scene = SyntheticScene::new(ctx, &renderer, &mesh, n_det, n_samples, 7).expect("scene");
    let cfg = EstimatorConfig { n_hyp, refine_logz_samples: 1024, seed: 11, ..Default::default() };
    let (sigmas, wrongs): (&[f64], &[f64]) =
        if full { (&[0.0, 1.0, 2.0, 4.0, 8.0], &[0.0, 0.25, 0.5, 0.75]) } else { (&[0.0], &[0.0]) };
    println!(
        "estimator accuracy: LM-O obj 5 (diameter {:.1} mm), {n_det} synthetic detections, {n_hyp} hypotheses, \
         m = {n_samples}, refinement on (GPU objective)",
        scene.diameter_mm
    );
    let t = Instant::now();
    let mut rows = Vec::new();
    for &w in wrongs {
        for &s in sigmas {
            let r = accuracy_row(ctx, &renderer, &scene, s, w, &cfg).expect("estimate");
            eprintln!("σ {s} wrong {w}: {:.1} s", t.elapsed().as_secs_f64());
            rows.push(r);
        }
    }
    println!("{}", format_table(&rows));
    println!("({:.1} s)", t.elapsed().as_secs_f64());
    // Refinement time per item, GPU objective vs the f64 CPU objective, same detections (σ = 1).
    for backend in [RefineBackend::Cpu, RefineBackend::Gpu] {
        let c = EstimatorConfig { refine_backend: backend, ..cfg };
        let r = accuracy_row(ctx, &renderer, &scene, 1.0, 0.0, &c).expect("estimate");
        println!(
            "refinement BFGS {backend:?}: {:.4} s per item ({} items in one call); refined median {:.3}° {:.2} mm",
            r.refine_s_per_item, r.detections, r.rot_deg, r.t_mm
        );
    }
}
