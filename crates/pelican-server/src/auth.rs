//! Bearer-token authentication as a tower layer in front of every service.
//!
//! Every call must carry `authorization: Bearer <token>` with one of the configured tokens;
//! otherwise it is answered UNAUTHENTICATED with one message for every cause (missing header,
//! wrong scheme, unknown token), so a caller learns nothing about which part failed. Tokens are
//! compared in constant time. `grpc.health.v1.Health` stays open so load balancers and
//! orchestrators can probe without a secret. With no tokens configured the layer lets every
//! call through (loopback development).

use std::path::Path;
use std::sync::Arc;
use std::task::{Context, Poll};

use futures::future::BoxFuture;

/// The one message every refused call gets.
pub const UNAUTHENTICATED_MESSAGE: &str = "missing or invalid bearer token";
/// Path prefix of the health service, which needs no token.
const OPEN_PREFIX: &str = "/grpc.health.v1.Health/";

/// Accepted tokens.
#[derive(Clone, Default)]
pub struct Tokens(Arc<Vec<Vec<u8>>>);

impl std::fmt::Debug for Tokens {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the secrets themselves.
        write!(f, "Tokens({} configured)", self.0.len())
    }
}

/// Failures to read tokens.
#[derive(Debug, thiserror::Error)]
pub enum TokenError {
    #[error("cannot read the token file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("token {index} of {origin} is empty or has whitespace inside")]
    Malformed { origin: String, index: usize },
}

impl Tokens {
    /// Tokens from a list, each non-empty without whitespace.
    pub fn new(tokens: Vec<String>, origin: &str) -> Result<Self, TokenError> {
        let mut out = Vec::with_capacity(tokens.len());
        for (index, token) in tokens.into_iter().enumerate() {
            if token.is_empty() || token.chars().any(char::is_whitespace) {
                return Err(TokenError::Malformed {
                    origin: origin.to_string(),
                    index,
                });
            }
            out.push(token.into_bytes());
        }
        Ok(Self(Arc::new(out)))
    }

    /// One token per non-empty line; lines starting with `#` are comments.
    pub fn from_file(path: &Path) -> Result<Self, TokenError> {
        Self::from_sources(Some(path), None)
    }

    /// Comma-separated tokens (e.g. from an environment variable).
    pub fn from_list(list: &str, origin: &str) -> Result<Self, TokenError> {
        Self::new(list_tokens(list), origin)
    }

    /// The tokens of an optional file (one per line, `#` comments) and an optional
    /// comma-separated list, together.
    pub fn from_sources(file: Option<&Path>, list: Option<&str>) -> Result<Self, TokenError> {
        let mut tokens = Vec::new();
        let mut origins = Vec::new();
        if let Some(path) = file {
            let text = std::fs::read_to_string(path).map_err(|source| TokenError::Read {
                path: path.display().to_string(),
                source,
            })?;
            tokens.extend(
                text.lines()
                    .map(str::trim)
                    .filter(|l| !l.is_empty() && !l.starts_with('#'))
                    .map(str::to_string),
            );
            origins.push(path.display().to_string());
        }
        if let Some(list) = list {
            tokens.extend(list_tokens(list));
            origins.push("the token list".to_string());
        }
        Self::new(tokens, &origins.join(" + "))
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Whether `presented` equals one of the tokens. Every token is compared in full, in time
    /// that depends only on the lengths, so timing does not reveal a matching prefix.
    pub fn accepts(&self, presented: &[u8]) -> bool {
        let mut accepted = false;
        for token in self.0.iter() {
            accepted |= constant_time_eq(token, presented);
        }
        accepted
    }
}

fn list_tokens(list: &str) -> Vec<String> {
    list.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(str::to_string)
        .collect()
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    let mut diff = (a.len() ^ b.len()) as u64;
    for i in 0..a.len().max(b.len()) {
        let x = a.get(i).copied().unwrap_or(0);
        let y = b.get(i).copied().unwrap_or(0);
        diff |= u64::from(x ^ y);
    }
    diff == 0
}

/// The layer; see the module doc.
#[derive(Debug, Clone, Default)]
pub struct AuthLayer {
    tokens: Tokens,
}

impl AuthLayer {
    pub fn new(tokens: Tokens) -> Self {
        Self { tokens }
    }
}

impl<S> tower::Layer<S> for AuthLayer {
    type Service = Auth<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Auth {
            inner,
            tokens: self.tokens.clone(),
        }
    }
}

/// The service produced by [`AuthLayer`].
#[derive(Debug, Clone)]
pub struct Auth<S> {
    inner: S,
    tokens: Tokens,
}

fn authorized<B>(tokens: &Tokens, request: &http::Request<B>) -> bool {
    if tokens.is_empty() || request.uri().path().starts_with(OPEN_PREFIX) {
        return true;
    }
    let Some(value) = request.headers().get(http::header::AUTHORIZATION) else {
        return false;
    };
    let bytes = value.as_bytes();
    match bytes.strip_prefix(b"Bearer ") {
        Some(token) => tokens.accepts(token),
        None => false,
    }
}

impl<S, B, R> tower::Service<http::Request<B>> for Auth<S>
where
    S: tower::Service<http::Request<B>, Response = http::Response<R>> + Clone + Send + 'static,
    S::Future: Send + 'static,
    R: Default + Send + 'static,
    B: Send + 'static,
{
    type Response = http::Response<R>;
    type Error = S::Error;
    type Future = BoxFuture<'static, Result<Self::Response, Self::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<B>) -> Self::Future {
        if authorized(&self.tokens, &request) {
            let future = self.inner.call(request);
            return Box::pin(future);
        }
        metrics::counter!("pelican_unauthenticated_total").increment(1);
        let response = tonic::Status::unauthenticated(UNAUTHENTICATED_MESSAGE).into_http::<R>();
        Box::pin(async move { Ok(response) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tokens_compare_exactly() {
        let tokens = Tokens::from_list("alpha123, beta456", "test").unwrap();
        assert!(tokens.accepts(b"alpha123"));
        assert!(tokens.accepts(b"beta456"));
        assert!(!tokens.accepts(b"alpha12"));
        assert!(!tokens.accepts(b"alpha1234"));
        assert!(!tokens.accepts(b""));
        assert!(!tokens.accepts(b"gamma"));
        assert!(format!("{tokens:?}").contains("2 configured"));
        assert!(!format!("{tokens:?}").contains("alpha"));
    }

    #[test]
    fn malformed_tokens_are_refused_by_position() {
        let err =
            Tokens::new(vec!["ok".into(), "has space".into()], "PELICAN_AUTH_TOKENS").unwrap_err();
        assert_eq!(
            err.to_string(),
            "token 1 of PELICAN_AUTH_TOKENS is empty or has whitespace inside"
        );
    }

    #[test]
    fn files_skip_comments_and_blank_lines() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("tokens");
        std::fs::write(&path, "# ci runner\nsecret-1\n\n  secret-2  \n").unwrap();
        let tokens = Tokens::from_file(&path).unwrap();
        assert!(tokens.accepts(b"secret-1") && tokens.accepts(b"secret-2"));
        assert!(!tokens.accepts(b"# ci runner"));
    }

    #[test]
    fn health_is_open_and_other_paths_need_the_header() {
        let tokens = Tokens::from_list("s3cret", "test").unwrap();
        let request = |path: &str, auth: Option<&str>| {
            let mut b = http::Request::builder().uri(path);
            if let Some(a) = auth {
                b = b.header("authorization", a);
            }
            b.body(()).unwrap()
        };
        assert!(authorized(
            &tokens,
            &request("/grpc.health.v1.Health/Check", None)
        ));
        assert!(!authorized(
            &tokens,
            &request("/pelican.v1.Evaluation/RankPolicies", None)
        ));
        assert!(!authorized(
            &tokens,
            &request("/pelican.v1.Evaluation/RankPolicies", Some("Basic s3cret"))
        ));
        assert!(authorized(
            &tokens,
            &request("/pelican.v1.Evaluation/RankPolicies", Some("Bearer s3cret"))
        ));
        assert!(authorized(
            &Tokens::default(),
            &request("/pelican.v1.Evaluation/RankPolicies", None)
        ));
    }
}
