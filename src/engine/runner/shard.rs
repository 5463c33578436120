//! Sharded runs: shard I of N takes the images at positions I, I + N, I + 2N, … of the run's fixed image order
//! ([`super::run_images`], after `max_images`), so N shards cover the run exactly once whichever machine runs
//! which. A shard writes an ordinary run folder plus `shard.json` (its shard, the member count and the whole run's
//! image list), which is what `merge` checks coverage against. The shard can come from the environment of an array
//! job ([`Shard::from_env`]): SLURM arrays, Kubernetes indexed Jobs, or posemble's own two variables.

use crate::{Error, Result};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::path::Path;

/// The file a shard writes into its run folder beside run.json.
pub const SHARD_FILE: &str = "shard.json";

/// The most shards of one run (a bound for the argument; a run has at most this many useful shards anyway).
pub const MAX_SHARDS: u32 = 1_000_000;

/// Variables [`Shard::from_env`] reads: any scheduler.
pub const ENV_INDEX: &str = "POSEMBLE_SHARD_INDEX";
/// The shard count for [`ENV_INDEX`] and for a Kubernetes indexed Job's `JOB_COMPLETION_INDEX`.
pub const ENV_COUNT: &str = "POSEMBLE_SHARD_COUNT";

/// Shard `index` of `count` (0 ≤ index < count ≤ [`MAX_SHARDS`]); 0/1 is the whole run. Only valid shards
/// exist: [`Shard::new`], parsing and deserialising all check.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "RawShard")]
pub struct Shard {
    index: u32,
    count: u32,
}

/// A shard as a file holds it, checked into a [`Shard`].
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawShard {
    index: u32,
    count: u32,
}

impl TryFrom<RawShard> for Shard {
    type Error = Error;

    fn try_from(r: RawShard) -> Result<Shard> {
        Shard::new(r.index, r.count)
    }
}

impl Default for Shard {
    fn default() -> Self {
        Shard::WHOLE
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl std::str::FromStr for Shard {
    type Err = Error;

    /// `I/N`, e.g. `0/4`.
    fn from_str(s: &str) -> Result<Shard> {
        let bad = |msg: &str| Error::invalid(format!("shard {s:?}"), msg);
        let (i, n) = s.split_once('/').ok_or_else(|| bad("expected I/N, e.g. 0/4 (shard I of N, 0 ≤ I < N)"))?;
        let num = |x: &str, what: &str| {
            x.trim().parse::<u32>().map_err(|_| bad(&format!("{what} {x:?} is not a non-negative integer")))
        };
        Shard::new(num(i, "the index I")?, num(n, "the count N")?)
    }
}

impl Shard {
    /// The whole run (no sharding).
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count`; errors unless 0 ≤ index < count ≤ [`MAX_SHARDS`].
    pub fn new(index: u32, count: u32) -> Result<Shard> {
        let what = || format!("shard {index}/{count}");
        if count == 0 || count > MAX_SHARDS {
            return Err(Error::invalid(what(), format!("the count N must be in 1..={MAX_SHARDS}")));
        }
        if index >= count {
            return Err(Error::invalid(what(), "the index I must be below the count N (0 ≤ I < N)"));
        }
        Ok(Shard { index, count })
    }

    /// The index I.
    pub fn index(&self) -> u32 {
        self.index
    }

    /// The count N.
    pub fn count(&self) -> u32 {
        self.count
    }

    /// Whether this is the whole run (N = 1).
    pub fn is_whole(&self) -> bool {
        self.count == 1
    }

    /// Whether the image at `position` of the run's order is this shard's.
    pub fn holds(&self, position: usize) -> bool {
        position % self.count as usize == self.index as usize
    }

    /// This shard's items of `all` (the run's order), in order.
    pub fn select<T: Copy>(&self, all: &[T]) -> Vec<T> {
        all.iter().enumerate().filter(|(p, _)| self.holds(*p)).map(|(_, &x)| x).collect()
    }

    /// The shard from an array job's environment; `get` reads a variable (`|k| std::env::var(k).ok()`). In order:
    /// 1. `POSEMBLE_SHARD_INDEX` and `POSEMBLE_SHARD_COUNT` (any scheduler);
    /// 2. SLURM arrays: `SLURM_ARRAY_TASK_ID` − `SLURM_ARRAY_TASK_MIN` (0 when unset) of `SLURM_ARRAY_TASK_COUNT`,
    ///    for an array of consecutive ids (`--array=0-7`, `--array=1-8`; a step other than 1 is refused);
    /// 3. Kubernetes indexed Jobs: `JOB_COMPLETION_INDEX` of `POSEMBLE_SHARD_COUNT` (set it to the Job's
    ///    `completions`).
    ///
    /// Gives the shard and the variables it came from; errors name the variable.
    pub fn from_env(get: impl Fn(&str) -> Option<String>) -> Result<(Shard, String)> {
        let num = |k: &str| -> Result<Option<u32>> {
            match get(k) {
                None => Ok(None),
                Some(v) => v.trim().parse::<u32>().map(Some).map_err(|_| {
                    Error::invalid(format!("environment variable {k}"), format!("{v:?} is not a non-negative integer"))
                }),
            }
        };
        let need = |k: &str, with: &str| -> Result<u32> {
            num(k)?.ok_or_else(|| Error::invalid(format!("environment variable {k}"), format!("not set ({with} is)")))
        };
        let named = |r: Result<Shard>, vars: &str| r.map_err(|e| e.context(format!("the shard from {vars}")));
        if let Some(i) = num(ENV_INDEX)? {
            let vars = format!("{ENV_INDEX}/{ENV_COUNT}");
            return Ok((named(Shard::new(i, need(ENV_COUNT, ENV_INDEX)?), &vars)?, vars));
        }
        if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
            let count = need("SLURM_ARRAY_TASK_COUNT", "SLURM_ARRAY_TASK_ID")?;
            if let Some(step) = num("SLURM_ARRAY_TASK_STEP")?.filter(|&s| s != 1) {
                return Err(Error::invalid(
                    "environment variable SLURM_ARRAY_TASK_STEP",
                    format!("{step}: shards need an array of consecutive task ids (e.g. --array=0-7)"),
                ));
            }
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let index = id.checked_sub(min).ok_or_else(|| {
                Error::invalid(
                    "environment variable SLURM_ARRAY_TASK_ID",
                    format!("{id} is below SLURM_ARRAY_TASK_MIN = {min}"),
                )
            })?;
            let vars = "SLURM_ARRAY_TASK_ID/SLURM_ARRAY_TASK_COUNT".to_string();
            return Ok((named(Shard::new(index, count), &vars)?, vars));
        }
        if let Some(i) = num("JOB_COMPLETION_INDEX")? {
            let vars = format!("JOB_COMPLETION_INDEX/{ENV_COUNT}");
            return Ok((named(Shard::new(i, need(ENV_COUNT, "JOB_COMPLETION_INDEX")?), &vars)?, vars));
        }
        Err(Error::invalid(
            "the shard's environment",
            format!(
                "none of {ENV_INDEX}, SLURM_ARRAY_TASK_ID (a SLURM array) or JOB_COMPLETION_INDEX (a Kubernetes \
                 indexed Job) is set"
            ),
        ))
    }
}

/// `shard.json`: written by a shard at each start, read by the merge.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct ShardFile {
    /// The whole run's images (scene id, image id), in run order, after `max_images`.
    pub(crate) images: Vec<(u32, u32)>,
    /// The engine's members (the CSVs to write).
    pub(crate) members: usize,
    /// Which shard.
    pub(crate) shard: Shard,
}

impl ShardFile {
    pub(crate) fn write(&self, dir: &Path) -> Result<()> {
        let path = dir.join(SHARD_FILE);
        // Through a Value, so that every map (the shard's included) is written in sorted key order.
        let text = serde_json::to_value(self)
            .map(|v| v.to_string())
            .map_err(|e| Error::invalid(path.display().to_string(), e.to_string()))?;
        std::fs::write(&path, text).map_err(|e| Error::io(&path, e))
    }

    /// Reads `dir/shard.json`; None when there is none. Errors name the file and field.
    pub(crate) fn read(dir: &Path) -> Result<Option<ShardFile>> {
        let path = dir.join(SHARD_FILE);
        if !path.is_file() {
            return Ok(None);
        }
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let v = crate::io::json_strict::parse_json_strict(&path, &bytes)?;
        let f: ShardFile = serde_json::from_value(v).map_err(|e| Error::parse(&path, "json", e.to_string()))?;
        Ok(Some(f))
    }
}

/// The first field (a dotted path, `engine.seed`) where two JSON values differ, with both values; None when equal.
pub(crate) fn first_difference(a: &Value, b: &Value) -> Option<(String, String, String)> {
    fn walk(a: &Value, b: &Value, at: &str) -> Option<(String, String, String)> {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
                keys.into_iter().find_map(|k| {
                    let path = if at.is_empty() { k.clone() } else { format!("{at}.{k}") };
                    match (x.get(k), y.get(k)) {
                        (Some(p), Some(q)) => walk(p, q, &path),
                        (p, q) => Some((path, show(p), show(q))),
                    }
                })
            }
            _ if a == b => None,
            _ => {
                Some((if at.is_empty() { "(the whole value)".into() } else { at.into() }, a.to_string(), b.to_string()))
            }
        }
    }
    fn show(v: Option<&Value>) -> String {
        v.map_or("(absent)".into(), Value::to_string)
    }
    walk(a, b, "")
}
