//! Times BOP's diameter (`posemble::geometry::diameter::max_pairwise_distance`) on 10⁶-point clouds of several
//! shapes, including the worst case for hull-based methods (every point on a sphere). Run in release:
//! `cargo run --release --example diameter_timing [n]`. Prints one line per shape: n, seconds, diameter.

use nalgebra::Vector3;
use posemble::geometry::diameter::diameter_with_stats;
use posemble::rng::CounterRng;
use std::time::Instant;

fn main() {
    let n: usize = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(1_000_000);
    let mut r = CounterRng::new(7, [0, 0, 0]);
    let normal3 = |r: &mut CounterRng| Vector3::new(r.next_normal(), r.next_normal(), r.next_normal());
    let shapes: Vec<(&str, Vec<Vector3<f64>>)> = vec![
        ("sphere surface r=50", (0..n).map(|_| normal3(&mut r).normalize() * 50.0).collect()),
        ("solid cube 100", (0..n).map(|_| Vector3::new(r.next_f64(), r.next_f64(), r.next_f64()) * 100.0).collect()),
        (
            "ellipsoid surface 120x40x20",
            (0..n).map(|_| normal3(&mut r).normalize().component_mul(&Vector3::new(120.0, 40.0, 20.0))).collect(),
        ),
        ("gaussian blob", (0..n).map(|_| normal3(&mut r) * 30.0).collect()),
    ];
    for (name, pts) in &shapes {
        // Through f32, as mesh vertices are.
        let pts: Vec<Vector3<f64>> = pts.iter().map(|p| p.map(|v| v as f32 as f64)).collect();
        let t = Instant::now();
        let (d, st) = diameter_with_stats(&pts).expect("diameter");
        let s = t.elapsed().as_secs_f64();
        println!(
            "{name:<28} n = {n:>8}  {s:>7.3} s  diameter {d} mm  searched {} points, {} node pairs, {} distances",
            st.points_searched, st.node_pairs, st.distances
        );
    }
    for path in std::env::args().skip(2) {
        let mesh = posemble::io::models::load_mesh(&path).expect("mesh");
        let t = Instant::now();
        let d = mesh.diameter_mm().expect("diameter");
        println!("{path}: n = {}  {:.3} s  diameter {d} mm", mesh.positions_mm.len(), t.elapsed().as_secs_f64());
    }
}
