//! Readers of the JSON inputs of `pelican rank` and `pelican calibrate`. Every error names the
//! file and the element at fault.

use std::path::Path;

use serde::Deserialize;

use crate::error::CliError;

/// Success rates in policy order, with names when the file gives them.
#[derive(Debug, Clone, PartialEq)]
pub struct RateFile {
    pub names: Option<Vec<String>>,
    pub rates: Vec<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum RateJson {
    Plain(Vec<f64>),
    Named { policies: Vec<NamedRate> },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct NamedRate {
    name: String,
    success_rate: f64,
}

/// Per-condition outcomes: estimate always, reference optionally.
#[derive(Debug, Clone, PartialEq)]
pub struct OutcomeFile {
    pub estimate: Vec<Vec<f64>>,
    pub reference: Option<Vec<Vec<f64>>>,
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum OutcomeJson {
    Plain(Vec<Vec<f64>>),
    Split {
        estimate: Vec<Vec<f64>>,
        #[serde(default)]
        reference: Option<Vec<Vec<f64>>>,
    },
}

#[derive(Debug, Deserialize)]
#[serde(untagged)]
enum LabelJson {
    Bool(bool),
    Int(i64),
}

fn read(path: &Path) -> Result<String, CliError> {
    std::fs::read_to_string(path).map_err(|source| CliError::Read {
        path: path.to_path_buf(),
        source,
    })
}

fn parse<T: serde::de::DeserializeOwned>(path: &Path, expected: &str) -> Result<T, CliError> {
    let text = read(path)?;
    serde_json::from_str(&text).map_err(|e| CliError::Input {
        path: path.to_path_buf(),
        reason: format!("expected {expected}: {e}"),
    })
}

pub fn read_rates(path: &Path) -> Result<RateFile, CliError> {
    let json: RateJson = parse(
        path,
        r#"a JSON array of success rates or {"policies":[{"name":..,"success_rate":..}]}"#,
    )?;
    Ok(match json {
        RateJson::Plain(rates) => RateFile { names: None, rates },
        RateJson::Named { policies } => RateFile {
            names: Some(policies.iter().map(|p| p.name.clone()).collect()),
            rates: policies.iter().map(|p| p.success_rate).collect(),
        },
    })
}

pub fn read_outcomes(path: &Path) -> Result<OutcomeFile, CliError> {
    let json: OutcomeJson = parse(
        path,
        r#"a JSON array (policies) of arrays (conditions) of outcomes, or {"estimate":[[..]],"reference":[[..]]}"#,
    )?;
    Ok(match json {
        OutcomeJson::Plain(estimate) => OutcomeFile {
            estimate,
            reference: None,
        },
        OutcomeJson::Split {
            estimate,
            reference,
        } => OutcomeFile {
            estimate,
            reference,
        },
    })
}

pub fn read_labels(path: &Path) -> Result<Vec<bool>, CliError> {
    let json: Vec<LabelJson> = parse(path, "a JSON array of true/false or 0/1")?;
    json.into_iter()
        .enumerate()
        .map(|(i, label)| match label {
            LabelJson::Bool(b) => Ok(b),
            LabelJson::Int(0) => Ok(false),
            LabelJson::Int(1) => Ok(true),
            LabelJson::Int(other) => Err(CliError::Input {
                path: path.to_path_buf(),
                reason: format!("element [{i}] must be true/false or 0/1, got {other}"),
            }),
        })
        .collect()
}

pub fn read_scores(path: &Path) -> Result<Vec<f64>, CliError> {
    parse(path, "a JSON array of numbers")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> tempfile::NamedTempFile {
        let f = tempfile::NamedTempFile::new().unwrap();
        std::fs::write(f.path(), text).unwrap();
        f
    }

    #[test]
    fn reads_both_rate_shapes() {
        let plain = read_rates(file("[0.1, 0.5]").path()).unwrap();
        assert_eq!(plain.rates, vec![0.1, 0.5]);
        assert_eq!(plain.names, None);
        let named = read_rates(
            file(
                r#"{"policies":[{"name":"a","success_rate":0.2},{"name":"b","success_rate":0.7}]}"#,
            )
            .path(),
        )
        .unwrap();
        assert_eq!(named.rates, vec![0.2, 0.7]);
        assert_eq!(named.names, Some(vec!["a".to_string(), "b".to_string()]));
    }

    #[test]
    fn rejects_garbage_with_the_path() {
        let f = file(r#"{"rates": 3}"#);
        let err = read_rates(f.path()).unwrap_err().to_string();
        assert!(err.contains(&f.path().display().to_string()), "{err}");
        assert!(err.contains("expected"), "{err}");
    }

    #[test]
    fn labels_accept_bools_and_bits_only() {
        assert_eq!(
            read_labels(file("[true, 0, 1]").path()).unwrap(),
            vec![true, false, true]
        );
        let err = read_labels(file("[1, 2]").path()).unwrap_err().to_string();
        assert!(err.contains("[1]"), "{err}");
    }

    #[test]
    fn outcomes_in_both_shapes() {
        let plain = read_outcomes(file("[[1,0],[0,0]]").path()).unwrap();
        assert_eq!(plain.estimate.len(), 2);
        assert!(plain.reference.is_none());
        let split =
            read_outcomes(file(r#"{"estimate":[[1,0],[0,0]],"reference":[[1,1],[0,1]]}"#).path())
                .unwrap();
        assert_eq!(split.reference.unwrap()[1], vec![0.0, 1.0]);
    }
}
