//! Reports: PNG plots of the calibration results ([`plots`]), the shipped font they (and later the egui debug
//! view) draw text with ([`font`]), the guard that keeps NaN/±∞ out of written JSON ([`finite`]), the
//! reliability diagrams of a calibration domain ([`domain_plots`]), and the typed reports of an engine run over a
//! BOP split ([`run`]: BOP19 AR per member and for the ensemble mean, calibration per representation).

pub mod domain_plots;
pub mod finite;
pub mod font;
pub mod loss_plot;
pub mod plots;
pub mod run;

pub use run::{run_reports, RunReports, RunReportsConfig};
