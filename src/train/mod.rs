//! SurfEmb training (spec surfemb-training.md): the data pipeline from a BOP `train_pbr` split to training items
//! ([`dataset`]: instances, filters, hold-out; [`crop`]: the random rotated crop and warpAffine; [`targets`]: the
//! amodal object-coordinate render, positives, negatives, whole items).

pub mod crop;
pub mod dataset;
pub mod targets;
pub mod augment;
