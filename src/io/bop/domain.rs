//! The paper's in-domain / out-of-domain split of GT instances (paper §Experiments).

use super::{GtInfo, GtInfoMap, GtMap};
use crate::{Error, Result};
use std::path::Path;

/// Minimum visib_fract of an in-domain instance (the paper's "at least 10 % visible").
pub const IN_DOMAIN_MIN_VISIB_FRACT: f64 = 0.1;
/// Minimum px_count_visib of an in-domain instance (the paper's "at least 1024 pixels").
pub const IN_DOMAIN_MIN_PX_COUNT_VISIB: u64 = 1024;

/// Which test subset a GT instance belongs to: the paper trains on instances with visib_fract ≥ 0.1 and
/// px_count_visib ≥ 1024, so those are in-domain; every other instance is out-of-domain. (The paper's sentence
/// for the out-of-domain set says "< 10 % and < 1024 px"; here an instance failing either test is out.)
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Domain {
    /// visib_fract ≥ 0.1 and px_count_visib ≥ 1024.
    In,
    /// Everything else.
    Out,
}

impl Domain {
    /// Classifies one instance from its GT info.
    pub fn of(info: &GtInfo) -> Domain {
        if info.visib_fract >= IN_DOMAIN_MIN_VISIB_FRACT && info.px_count_visib >= IN_DOMAIN_MIN_PX_COUNT_VISIB {
            Domain::In
        } else {
            Domain::Out
        }
    }
}

/// One GT instance, addressed the way mask files and BOP evaluation address it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct GtInstance {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Position in the image's scene_gt list.
    pub gt_id: usize,
    /// Object id.
    pub obj_id: u32,
}

/// GT instances split into the paper's in-domain and out-of-domain test sets.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct DomainSplit {
    /// visib_fract ≥ 0.1 and px_count_visib ≥ 1024.
    pub in_domain: Vec<GtInstance>,
    /// The rest.
    pub out_of_domain: Vec<GtInstance>,
}

pub(crate) fn info_for<'a>(
    info_path: &Path,
    gt: &GtMap,
    info: &'a GtInfoMap,
    im_id: u32,
) -> Result<(&'a [GtInfo], usize)> {
    let n_gt = gt.get(&im_id).map_or(0, |l| l.len());
    let infos = info
        .get(&im_id)
        .ok_or_else(|| Error::parse(info_path, format!("image \"{im_id}\""), "missing (scene_gt.json has it)"))?;
    if infos.len() != n_gt {
        return Err(Error::parse(
            info_path,
            format!("image \"{im_id}\""),
            format!("has {} GT info entries but scene_gt.json has {n_gt} GT", infos.len()),
        ));
    }
    Ok((infos, n_gt))
}

/// Splits every GT instance of a scene. `info_path` only names the file in errors (GT/info length mismatch).
pub fn split_gt_instances(scene_id: u32, gt: &GtMap, info: &GtInfoMap, info_path: &Path) -> Result<DomainSplit> {
    let mut out = DomainSplit::default();
    for (&im_id, list) in gt {
        let (infos, _) = info_for(info_path, gt, info, im_id)?;
        for (gt_id, (g, i)) in list.iter().zip(infos).enumerate() {
            let inst = GtInstance { scene_id, im_id, gt_id, obj_id: g.obj_id };
            match Domain::of(i) {
                Domain::In => out.in_domain.push(inst),
                Domain::Out => out.out_of_domain.push(inst),
            }
        }
    }
    Ok(out)
}
