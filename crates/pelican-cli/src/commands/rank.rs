//! `pelican rank`: ranking statistics from JSON files, computed by the same engine code as the
//! `Evaluation.RankPolicies` RPC.

use pelican_engine::ranking::{self, BootstrapInput, PolicyInput, ValidRankPolicies};

use crate::cli::{OutputFormat, RankArgs};
use crate::error::CliError;
use crate::input::{self, OutcomeFile, RateFile};
use crate::output;

/// Largest difference tolerated between a rate in --estimate/--reference and the mean of the
/// per-condition outcomes of the same policy; larger means the files describe different data.
const RATE_MISMATCH_TOLERANCE: f64 = 1e-6;

pub fn run(args: RankArgs) -> Result<(), CliError> {
    let estimate = input::read_rates(&args.estimate)?;
    let reference = input::read_rates(&args.reference)?;
    let outcomes = args
        .outcomes
        .as_deref()
        .map(input::read_outcomes)
        .transpose()?;
    let policies = policy_inputs(&args, &estimate, &reference, outcomes.as_ref())?;
    let request = ValidRankPolicies::new(
        policies,
        Some(BootstrapInput {
            resamples: args.resamples,
            confidence: args.confidence,
            seed: args.seed,
        }),
    )?;
    let report = ranking::rank_policies(&request)?;
    let text = match args.format {
        OutputFormat::Json => output::ranking_json(&report),
        OutputFormat::Table => output::ranking_table(&report),
    };
    println!("{text}");
    Ok(())
}

fn policy_inputs(
    args: &RankArgs,
    estimate: &RateFile,
    reference: &RateFile,
    outcomes: Option<&OutcomeFile>,
) -> Result<Vec<PolicyInput>, CliError> {
    if estimate.rates.len() != reference.rates.len() {
        return Err(CliError::Input {
            path: args.reference.clone(),
            reason: format!(
                "has {} policies but {} has {}",
                reference.rates.len(),
                args.estimate.display(),
                estimate.rates.len()
            ),
        });
    }
    let names = match (&estimate.names, &reference.names) {
        (Some(e), Some(r)) => {
            if let Some(i) = (0..e.len()).find(|&i| e[i] != r[i]) {
                return Err(CliError::Input {
                    path: args.reference.clone(),
                    reason: format!(
                        "policy [{i}] is `{}` but {} names it `{}`: both files must list policies in the same order",
                        r[i],
                        args.estimate.display(),
                        e[i]
                    ),
                });
            }
            e.clone()
        }
        (Some(n), None) | (None, Some(n)) => n.clone(),
        (None, None) => (0..estimate.rates.len())
            .map(|i| format!("policy_{i}"))
            .collect(),
    };
    let mut policies: Vec<PolicyInput> = (0..estimate.rates.len())
        .map(|i| PolicyInput {
            name: names[i].clone(),
            estimated_success_rate: estimate.rates[i],
            reference_success_rate: reference.rates[i],
            ..Default::default()
        })
        .collect();
    if let (Some(outcomes), Some(path)) = (outcomes, &args.outcomes) {
        attach_outcomes(&mut policies, outcomes, path)?;
    }
    Ok(policies)
}

/// Attaches per-condition outcomes after checking that they agree with the rates given, so the
/// point estimates and the intervals describe the same data.
fn attach_outcomes(
    policies: &mut [PolicyInput],
    outcomes: &OutcomeFile,
    path: &std::path::Path,
) -> Result<(), CliError> {
    /// The rate a set of outcomes must agree with, and where the outcomes go.
    type Slot = fn(&mut PolicyInput) -> (f64, &mut Vec<f64>);
    type Rows<'a> = Option<&'a Vec<Vec<f64>>>;
    let sets: [(&str, Rows<'_>, Slot); 2] = [
        ("estimate", Some(&outcomes.estimate), |p| {
            (p.estimated_success_rate, &mut p.estimated_outcomes)
        }),
        ("reference", outcomes.reference.as_ref(), |p| {
            (p.reference_success_rate, &mut p.reference_outcomes)
        }),
    ];
    for (label, set, slot) in sets {
        let Some(set) = set else { continue };
        if set.len() != policies.len() {
            return Err(CliError::Input {
                path: path.to_path_buf(),
                reason: format!(
                    "`{label}` has outcomes for {} policies, the rate files have {}",
                    set.len(),
                    policies.len()
                ),
            });
        }
        for (i, (policy, row)) in policies.iter_mut().zip(set).enumerate() {
            let (rate, target) = slot(policy);
            if !row.is_empty() {
                let mean = row.iter().sum::<f64>() / row.len() as f64;
                if (mean - rate).abs() > RATE_MISMATCH_TOLERANCE {
                    return Err(CliError::Input {
                        path: path.to_path_buf(),
                        reason: format!(
                            "`{label}[{i}]` averages {mean} but the {label} rate of that policy is {rate}"
                        ),
                    });
                }
            }
            *target = row.clone();
        }
    }
    Ok(())
}
