//! Total and active parameter counts of a configuration, computed without allocating
//! (the report's TODO asks for Dense vs MoE totals; Sec. 3.3).

use serde::Serialize;

use super::config::DitConfig;
use super::error::Result;
use super::model::WorldModel;
use super::params::Params;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ParamCount {
    pub total: u64,
    /// Parameters touched per token: routed experts count `top_k / num_routed` of theirs.
    pub active: u64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct ParamReport {
    /// The configuration with dense FFNs (`moe = None`).
    pub dense: ParamCount,
    /// The configuration with its MoE (equal to `dense` when `cfg.moe` is `None`).
    pub moe: ParamCount,
}

/// Count the parameters of `cfg` by building it in counting mode (stride-0 tensors).
pub fn count(cfg: &DitConfig) -> Result<ParamCount> {
    let params = Params::counting();
    let _model = WorldModel::new(cfg, &params)?;
    let counts = params.recorded_counts().unwrap_or_default();
    let total: u64 = counts.values().map(|&c| c as u64).sum();
    let routed: u64 = counts
        .iter()
        .filter(|(name, _)| name.contains(".moe.routed."))
        .map(|(_, &c)| c as u64)
        .sum();
    let active = match &cfg.moe {
        Some(m) => total - routed + routed * m.top_k as u64 / m.num_routed as u64,
        None => total,
    };
    Ok(ParamCount { total, active })
}

/// Dense and MoE counts of `cfg`.
pub fn parameter_report(cfg: &DitConfig) -> Result<ParamReport> {
    let mut dense_cfg = cfg.clone();
    dense_cfg.moe = None;
    Ok(ParamReport {
        dense: count(&dense_cfg)?,
        moe: count(cfg)?,
    })
}
