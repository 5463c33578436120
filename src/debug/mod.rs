//! The debug view: what the ensemble saw for one detection, laid out with egui and rendered headless (egui-wgpu
//! on the same device) to a PNG. Takes a [`DebugView`] (images, per-component standard deviations, reliability
//! curves) and gives pixels; image helpers turn raw stage outputs (probabilities, 12-D queries, masks, scores)
//! into colour images.

pub mod detection;
pub mod images;
#[cfg(feature = "debug-ui")]
pub mod view;

pub use detection::detection_view;
pub use images::{heatmap, overlay_masks, pca_rgb, DebugImage};
#[cfg(feature = "debug-ui")]
pub use view::render_view;

/// A line on the reliability diagram: observed level p̂ against expected level p.
#[derive(Clone, Debug)]
pub struct Curve {
    /// Legend text (e.g. "quaternion, UCS 0.93").
    pub label: String,
    /// (p, p̂) pairs in [0, 1].
    pub points: Vec<(f64, f64)>,
    /// Line colour.
    pub rgb: [u8; 3],
}

/// Everything one debug view shows.
#[derive(Clone, Debug, Default)]
pub struct DebugView {
    /// Headline, e.g. "scene 1 · image 2 · detection 0 · obj 3".
    pub title: String,
    /// Second line, e.g. what kind of ensemble ran (simulated or trained weights).
    pub subtitle: String,
    /// Image panels in order, each with its caption.
    pub panels: Vec<(String, DebugImage)>,
    /// Per representation, the per-component standard deviations (name, value with unit in the name).
    pub std_table: Vec<(String, Vec<(String, f64)>)>,
    /// Reliability diagram curves (the diagonal is drawn always).
    pub reliability: Vec<Curve>,
    /// Free lines of text under the title (poses, scores, timings).
    pub notes: Vec<String>,
}
