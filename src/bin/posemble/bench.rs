//! `posemble bench`: placeholder replaced below.
use anyhow::Result;
use serde_json::Value;

#[derive(clap::Args, Clone, Debug)]
pub struct BenchArgs {
    /// Small sizes (what CI runs so the harness cannot rot).
    #[arg(long)]
    pub quick: bool,
}

pub fn bench(_a: &BenchArgs) -> Result<Value> {
    anyhow::bail!("not yet")
}
