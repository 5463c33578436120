//! Training checkpoints: one safetensors file with the member's parameters and buffers under SurfEmb's keys, the
//! Adam moments under `optim.m1/KEY` and `optim.m2/KEY`, and in the metadata the optimizer step, each moment's
//! step count and the run's configuration (JSON), so that `--resume` continues bit for bit.

use super::optim::MomentState;
use crate::nets::burn_net::BurnMember;
use crate::nets::state_dict::{StateDict, Tensor};
use crate::nets::weights::{read_safetensors, write_safetensors, MemberWeights};
use crate::{Error, Result};
use std::collections::BTreeMap;
use std::path::Path;

const M1: &str = "optim.m1/";
const M2: &str = "optim.m2/";

/// What a checkpoint restores.
pub struct Checkpoint {
    /// The member (parameters and BatchNorm buffers).
    pub weights: MemberWeights,
    /// Adam moments per parameter, in [`BurnMember::params`] order.
    pub moments: Vec<Option<MomentState>>,
    /// Optimizer steps taken.
    pub step: u64,
    /// The configuration JSON the run was started with.
    pub config_json: String,
}

/// Writes `member`, its moments and `step` to `path` (through a temporary file, so a crash never leaves half a
/// checkpoint).
pub fn save(
    path: &Path,
    member: &BurnMember,
    moments: &[Option<MomentState>],
    step: u64,
    config_json: &str,
) -> Result<()> {
    let mut sd = member.state_dict()?;
    let mut times = BTreeMap::new();
    for (p, m) in member.params().iter().zip(moments) {
        if let Some(m) = m {
            sd.insert(format!("{M1}{}", p.key), Tensor { shape: p.shape.clone(), data: m.m1.clone() });
            sd.insert(format!("{M2}{}", p.key), Tensor { shape: p.shape.clone(), data: m.m2.clone() });
            times.insert(p.key.clone(), m.time);
        }
    }
    let mut meta = BTreeMap::new();
    meta.insert("posemble.train.step".to_string(), step.to_string());
    meta.insert(
        "posemble.train.adam_time".to_string(),
        serde_json::to_string(&times).map_err(|e| Error::invalid("JSON", e.to_string()))?,
    );
    meta.insert("posemble.train.config".to_string(), config_json.to_string());
    let tmp = path.with_extension("safetensors.tmp");
    write_safetensors(&tmp, &sd, meta)?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

/// Reads a checkpoint written by [`save`]; `layout` gives the parameter order of the member being resumed.
pub fn load(path: &Path, layout: &BurnMember) -> Result<Checkpoint> {
    let (sd, meta) = read_with_metadata(path)?;
    let field = |k: &str| meta.get(k).ok_or_else(|| Error::parse(path, format!("__metadata__.{k}"), "missing"));
    let step: u64 = field("posemble.train.step")?
        .parse()
        .map_err(|e| Error::parse(path, "__metadata__.posemble.train.step", format!("{e}")))?;
    let times: BTreeMap<String, usize> = serde_json::from_str(field("posemble.train.adam_time")?)
        .map_err(|e| Error::parse(path, "__metadata__.posemble.train.adam_time", e.to_string()))?;
    let config_json = field("posemble.train.config")?.clone();
    let weights_sd: StateDict =
        sd.iter().filter(|(k, _)| !k.starts_with("optim.")).map(|(k, v)| (k.clone(), v.clone())).collect();
    let weights = MemberWeights::from_state_dict(&weights_sd, path)?;
    let mut moments = Vec::new();
    for p in layout.params() {
        moments.push(match times.get(&p.key) {
            None => None,
            Some(&time) => {
                let get = |prefix: &str| {
                    sd.get(&format!("{prefix}{}", p.key))
                        .map(|t| t.data.clone())
                        .ok_or_else(|| Error::parse(path, format!("{prefix}{}", p.key), "missing tensor"))
                };
                Some(MomentState { time, m1: get(M1)?, m2: get(M2)? })
            }
        });
    }
    Ok(Checkpoint { weights, moments, step, config_json })
}

/// The tensors and the `__metadata__` map of a safetensors file.
fn read_with_metadata(path: &Path) -> Result<(StateDict, BTreeMap<String, String>)> {
    let sd = read_safetensors(path)?;
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let n = u64::from_le_bytes(
        bytes.get(..8).and_then(|b| b.try_into().ok()).ok_or_else(|| Error::parse(path, "header", "too short"))?,
    ) as usize;
    let header = bytes.get(8..8usize.saturating_add(n)).ok_or_else(|| Error::parse(path, "header", "truncated"))?;
    let v: serde_json::Value =
        serde_json::from_slice(header).map_err(|e| Error::parse(path, "header", e.to_string()))?;
    let meta = v
        .get("__metadata__")
        .and_then(|m| m.as_object())
        .map(|m| m.iter().filter_map(|(k, v)| Some((k.clone(), v.as_str()?.to_string()))).collect())
        .unwrap_or_default();
    Ok((sd, meta))
}
