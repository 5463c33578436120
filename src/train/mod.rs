//! SurfEmb training (spec surfemb-training.md): the data pipeline from a BOP `train_pbr` split to training items
//! ([`dataset`]: instances, filters, hold-out; [`crop`]: the random rotated crop and warpAffine; [`targets`]: the
//! amodal object-coordinate render, positives, negatives, whole items; [`augment`]: the photometric ops), then
//! the loop itself ([`trainer`]) with its loss ([`loss`]), optimiser ([`optim`]) and checkpoints ([`checkpoint`]),
//! on the networks in burn ([`crate::nets::burn_net`]).

pub mod augment;
pub mod checkpoint;
pub mod crop;
pub mod dataset;
pub mod loss;
pub mod optim;
pub mod targets;
pub mod trainer;
