//! Evaluation.StartEvaluation / GetEvaluation / WatchEvaluation / CancelEvaluation: the first
//! byte picks the message, the rest is its wire form; run ids and suite names are checked, and
//! an inline suite is parsed and validated as `ValidSuite` (TOML, without reading datasets).
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use pelican_engine::runs::manager::check_run_id;
use pelican_engine::suite::{ValidSuite, check_identifier};
use pelican_engine::validation::FieldPath;
use pelican_proto::v1;
use prost::Message;

fuzz_target!(|data: &[u8]| {
    let Some((&which, bytes)) = data.split_first() else {
        return;
    };
    match which % 4 {
        0 => {
            let Ok(v1::StartEvaluationRequest {
                suite,
                resume_run_id,
            }) = v1::StartEvaluationRequest::decode(bytes)
            else {
                return;
            };
            if !resume_run_id.is_empty() {
                let _ = check_run_id("resume_run_id", &resume_run_id);
            }
            match suite {
                Some(v1::start_evaluation_request::Suite::SuiteName(name)) => {
                    let _ = check_identifier(&FieldPath::root("suite_name"), &name);
                }
                Some(v1::start_evaluation_request::Suite::SuiteToml(text)) => {
                    let _ = ValidSuite::parse(&text, Path::new("/nonexistent/suites"));
                }
                None => {}
            }
        }
        1 => {
            if let Ok(v1::GetEvaluationRequest { run_id }) = v1::GetEvaluationRequest::decode(bytes)
            {
                let _ = check_run_id("run_id", &run_id);
            }
        }
        2 => {
            if let Ok(v1::WatchEvaluationRequest { run_id }) =
                v1::WatchEvaluationRequest::decode(bytes)
            {
                let _ = check_run_id("run_id", &run_id);
            }
        }
        _ => {
            if let Ok(v1::CancelEvaluationRequest { run_id }) =
                v1::CancelEvaluationRequest::decode(bytes)
            {
                let _ = check_run_id("run_id", &run_id);
            }
        }
    }
});
