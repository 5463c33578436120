//! Times one ResNet18 stage and the full SurfEmb U-Net (encoder + one decoder + head, w = 1, BatchNorm in train
//! mode) forward and forward+backward on each candidate tensor library's CPU path. Prints one JSON line per case.
//! The same model is written twice, once per library, op for op; `nets_lib.py` is the PyTorch twin.
//! Times: the fastest of `reps` after one warm-up.
//! Usage: nets-lib-bench LIB [reps]   with LIB ∈ candle | burn-flex | burn-ndarray

mod burn_impl;
mod candle_impl;

use std::time::Instant;

/// (cin, cout, k, stride) of every conv, in forward order, for FLOP counting.
pub struct Case {
    pub name: &'static str,
    pub res: usize,
    pub batch: usize,
}

pub const CASES: [Case; 4] = [
    Case { name: "sgemm_1024", res: 1024, batch: 1 },
    Case { name: "resnet18_layer1_56px", res: 56, batch: 8 },
    Case { name: "unet_64px", res: 64, batch: 8 },
    Case { name: "unet_96px", res: 96, batch: 8 },
];

/// Runs `f` once to warm up, then `reps` times; the fastest wall time, s (the least disturbed by other load on a
/// shared 2-core machine).
pub fn time(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    (0..reps)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
}

/// Forward MACs of one crop of the U-Net at `res` (w = 1), or of layer1 at its input side `res`.
pub fn macs(case: &Case) -> f64 {
    let conv = |cin: f64, cout: f64, k: f64, side: f64| cin * cout * k * k * side * side;
    if case.name.starts_with("sgemm") {
        return (case.res as f64).powi(3);
    }
    if case.name.starts_with("resnet") {
        return 4.0 * conv(64.0, 64.0, 3.0, case.res as f64);
    }
    let r = case.res as f64;
    let mut m = conv(3.0, 64.0, 7.0, r / 2.0);
    let ch = [64.0, 128.0, 256.0, 512.0];
    let sides = [r / 4.0, r / 8.0, r / 16.0, r / 32.0];
    for l in 0..4 {
        let cin = if l == 0 { 64.0 } else { ch[l - 1] };
        m += conv(cin, ch[l], 3.0, sides[l]) + 3.0 * conv(ch[l], ch[l], 3.0, sides[l]);
        if l > 0 {
            m += conv(cin, ch[l], 1.0, sides[l]);
        }
    }
    let skip = [(64.0, r / 2.0), (64.0, r / 4.0), (128.0, r / 8.0), (256.0, r / 16.0), (512.0, r / 32.0)];
    m += skip.iter().map(|&(c, s)| conv(c, c, 1.0, s)).sum::<f64>();
    let up = [(768.0, 512.0, r / 16.0), (640.0, 256.0, r / 8.0), (320.0, 256.0, r / 4.0), (320.0, 128.0, r / 2.0)];
    m += up.iter().map(|&(ci, co, s)| conv(ci, co, 3.0, s)).sum::<f64>();
    m += conv(128.0, 64.0, 3.0, r) + conv(64.0, 13.0, 1.0, r);
    m
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let lib = args.get(1).map(String::as_str).unwrap_or("candle");
    let reps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(3);
    for case in &CASES {
        let (fwd, fwdbwd) = match lib {
            "candle" => candle_impl::run(case, reps),
            "burn-flex" => burn_impl::run(case, reps, burn::tensor::Device::flex()),
            "burn-ndarray" => burn_impl::run(case, reps, ndarray_device()),
            other => panic!("unknown library {other}"),
        };
        let gflop = 2.0 * macs(case) * case.batch as f64 / 1e9;
        let fb = if fwdbwd.is_nan() { "null".to_string() } else { format!("{fwdbwd:.4}") };
        println!(
            "{{\"lib\":\"{lib}\",\"case\":\"{}\",\"res\":{},\"batch\":{},\"fwd_s\":{fwd:.5},\"fwdbwd_s\":{fb},\"fwd_gflop\":{gflop:.3}}}",
            case.name, case.res, case.batch
        );
    }
}

/// burn-ndarray is deprecated in 0.22 in favour of flex; it is measured anyway, as the issue names it.
#[allow(deprecated)]
fn ndarray_device() -> burn::tensor::Device {
    burn::tensor::Device::ndarray()
}
