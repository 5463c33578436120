//! The reliability diagrams of one calibration domain report (`posemble uncertainty` and a run's reports): per
//! representation its components and their pooled curve, then the representations' pooled curves together.

use crate::calibration::evaluation::DomainReport;
use crate::report::plots::{plot_reliability, Curve};
use crate::Result;
use std::path::{Path, PathBuf};

/// Writes `reliability_DOMAIN_REPRESENTATION.png` per representation and `reliability_DOMAIN_representations.png`
/// into `out`; gives their paths in that order, none for a domain without representations (no instance).
pub fn plots_for_domain(out: &Path, d: &DomainReport) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    if d.representations.is_empty() {
        return Ok(files);
    }
    let title_domain = d.domain.replace('_', "-");
    let mut pooled = Vec::new();
    for r in &d.representations {
        let mut curves: Vec<Curve<'_>> = r
            .components
            .iter()
            .map(|c| Curve { label: c.component.clone(), diagram: &c.reliability, ucs: c.metrics.ucs })
            .collect();
        if let Some(p) = &r.pooled {
            curves.push(Curve { label: "pooled".into(), diagram: &p.reliability, ucs: p.metrics.ucs });
            pooled.push(Curve { label: r.representation.clone(), diagram: &p.reliability, ucs: p.metrics.ucs });
        }
        let f = out.join(format!("reliability_{}_{}.png", d.domain, r.representation));
        plot_reliability(
            &f,
            &format!("{} — {} ({} instances)", r.representation, title_domain, d.instances),
            "expected confidence level p",
            &curves,
        )?;
        files.push(f);
    }
    let f = out.join(format!("reliability_{}_representations.png", d.domain));
    plot_reliability(
        &f,
        &format!("Pooled per representation — {} ({} instances)", title_domain, d.instances),
        "expected confidence level p",
        &pooled,
    )?;
    files.push(f);
    Ok(files)
}
