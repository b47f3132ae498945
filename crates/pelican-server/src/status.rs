//! The one mapping from engine errors to gRPC status codes. The `match` is exhaustive with no
//! wildcard, so a new `EngineError` variant fails to compile here until its code is chosen.

use pelican_engine::EngineError;
use tonic::{Code, Status};

/// Longest status message sent, in bytes. Messages may quote request values (names, ids); the
/// bound keeps an oversized value from being echoed into the `grpc-message` trailer, where
/// HTTP/2 header limits would turn a clean INVALID_ARGUMENT into a broken connection.
pub const MAX_MESSAGE_BYTES: usize = 2048;

const TRUNCATED: &str = " ... (message truncated)";

fn bounded(mut message: String) -> String {
    if message.len() <= MAX_MESSAGE_BYTES {
        return message;
    }
    let mut cut = MAX_MESSAGE_BYTES - TRUNCATED.len();
    while !message.is_char_boundary(cut) {
        cut -= 1;
    }
    message.truncate(cut);
    message.push_str(TRUNCATED);
    message
}

/// Converts an engine error to the status a client sees. Internal details go to the log, not
/// to the client.
pub fn to_status(error: EngineError) -> Status {
    let message = bounded(error.to_string());
    match error {
        EngineError::Invalid(_) => Status::invalid_argument(message),
        EngineError::NotImplemented(_) => Status::unimplemented(message),
        EngineError::Unavailable { .. } => Status::unavailable(message),
        EngineError::Overloaded { retry_after_ms, .. }
        | EngineError::MemoryExhausted { retry_after_ms, .. } => {
            let mut status = Status::resource_exhausted(message);
            // Standard hint that gRPC clients and proxies understand.
            if let Ok(value) = format!("{}", retry_after_ms.div_ceil(1000).max(1)).parse() {
                status.metadata_mut().insert("retry-after", value);
            }
            status
        }
        EngineError::SessionLimit { .. } => Status::resource_exhausted(message),
        EngineError::DeadlineExceeded { .. } | EngineError::BudgetExhausted { .. } => {
            Status::deadline_exceeded(message)
        }
        EngineError::Cancelled { .. } => Status::cancelled(message),
        EngineError::NotFound { .. } => Status::not_found(message),
        EngineError::FailedPrecondition { .. } => Status::failed_precondition(message),
        EngineError::Internal(detail) => {
            tracing::error!(%detail, "internal error");
            Status::new(Code::Internal, "internal error; see the server log")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pelican_engine::ValidationError;
    use pelican_engine::components::Component;

    #[test]
    fn each_error_has_its_code() {
        let cases = [
            (
                EngineError::Invalid(ValidationError::new(
                    "policies",
                    "needs at least 2 entries, got 1",
                )),
                Code::InvalidArgument,
            ),
            (
                EngineError::NotImplemented(Component::WorldModel),
                Code::Unimplemented,
            ),
            (
                EngineError::Unavailable {
                    component: Component::Evaluator,
                    reason: "no model folder given".into(),
                },
                Code::Unavailable,
            ),
            (
                EngineError::Overloaded {
                    what: "selection queue".into(),
                    limit: 8,
                    retry_after_ms: 1500,
                },
                Code::ResourceExhausted,
            ),
            (
                EngineError::DeadlineExceeded {
                    stage: "rollout".into(),
                },
                Code::DeadlineExceeded,
            ),
            (
                EngineError::Cancelled {
                    stage: "rollout".into(),
                },
                Code::Cancelled,
            ),
            (
                EngineError::NotFound {
                    kind: "run",
                    name: "x".into(),
                },
                Code::NotFound,
            ),
            (
                EngineError::FailedPrecondition {
                    reason: "run `r1` is already running".into(),
                },
                Code::FailedPrecondition,
            ),
            (
                EngineError::SessionLimit {
                    reason: "idle for longer than 60000 ms".into(),
                },
                Code::ResourceExhausted,
            ),
            (EngineError::Internal("bug".into()), Code::Internal),
        ];
        for (error, code) in cases {
            assert_eq!(to_status(error).code(), code);
        }
    }

    #[test]
    fn messages_name_field_and_component() {
        let status = to_status(EngineError::Invalid(ValidationError::new(
            "policies[1].estimated_success_rate",
            "must be within [0, 1], got 1.5",
        )));
        assert_eq!(
            status.message(),
            "`policies[1].estimated_success_rate`: must be within [0, 1], got 1.5"
        );
        let status = to_status(EngineError::NotImplemented(Component::WorldModel));
        assert!(
            status.message().contains("world model"),
            "{}",
            status.message()
        );
        let status = to_status(EngineError::Overloaded {
            what: "q".into(),
            limit: 1,
            retry_after_ms: 1500,
        });
        assert_eq!(status.metadata().get("retry-after").unwrap(), "2");
        let status = to_status(EngineError::Internal("secret path /x".into()));
        assert!(!status.message().contains("secret"));
    }

    #[test]
    fn long_messages_are_cut_at_a_char_boundary() {
        let status = to_status(EngineError::NotFound {
            kind: "run",
            name: "é".repeat(10_000),
        });
        assert!(status.message().len() <= MAX_MESSAGE_BYTES);
        assert!(status.message().ends_with("(message truncated)"));
        let short = to_status(EngineError::NotFound {
            kind: "run",
            name: "r1".into(),
        });
        assert_eq!(short.message(), "run `r1` not found");
    }
}
