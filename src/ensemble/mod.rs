//! Ensemble statistics (CPU, f64). Takes N member poses per detection (from our pipeline or any BOP19 CSV per
//! member) and the object's symmetries; gives the members aligned to the best-scoring one ([`align_members`]),
//! the mean pose and the per-component mean and std in every rotation representation and the translation
//! ([`ensemble_stats`], [`EnsembleStats`]), the query-image calibration set ([`query_calibration_set`]), and ensemble mean poses from per-member BOP19
//! results ([`ensemble_mean_results`]).
//! The calibration of these Gaussians over a data set is [`crate::calibration`]'s job.

pub mod alignment;
pub mod query_calibration;
pub mod results;
pub mod statistics;

pub use alignment::{align_members, align_to, AlignedMembers, ContinuousMode, MemberPose};
pub use query_calibration::{
    query_calibration_run, QueryCalibration, QueryCalibrationConfig, QueryCalibrationReport, QueryCalibrationRun,
};
pub use results::{ensemble_mean_results, EnsembleMean};
pub use statistics::{
    ensemble_stats, mean_std, query_calibration_set, Components, EnsembleStats, MinMax, Representation, RotationMean,
    StatsConfig,
};
