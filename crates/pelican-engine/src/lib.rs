//! pelican's engine: the jobs the service exists for, independent of any wire format.
//!
//! Module map:
//! - [`validation`]: [`ValidationError`], the one error for rejected input; it names the field
//!   path (as spelled in the API) and the limit that was broken.
//! - [`ranking`]: policy ranking from success rates (report Sec. 4.6): [`ranking::ValidRankPolicies`]
//!   is the only way in, so the statistics never see unchecked input.
//! - [`error`]: [`EngineError`], the domain errors the server maps to gRPC status codes.
//! - [`components`]: the named components whose absence an RPC reports.
//! - [`backend`]: model backends on dedicated threads behind bounded, batching queues.
//! - [`embodiment`]: registry queries, trajectory validation and action-video rendering.
//! - [`evaluator`]: the VLM evaluator job (report Sec. 4.1) on its own thread.
//! - [`world_model`]: the world-model rollout job (report Sec. 3.4): render, encode, roll out
//!   and decode M candidates on the model's own thread, streaming each as it finishes.
//! - [`imagination`]: imagine-then-judge: world-model rollouts of M candidates scored by the
//!   evaluator, with an anytime budget; shared by selection and evaluation runs.
//! - [`memory`]: the server-wide memory budget every rollout request is admitted against,
//!   from a cost computed from its shapes before any work starts.
//! - [`session`]: imagination sessions (report Sec. 4.8): a policy acts in the world model
//!   chunk by chunk, the backbone's state kept between chunks, with the evaluator's scores
//!   and the dense reward of the prefix so far; limits per session and per server.
//! - [`selection`]: Best-of-N action selection (report Sec. 4.7): rules, anytime budget and
//!   the content-addressed cache.
//! - [`model_version`]: checkpoint identities (SHA-256 over files).
//! - [`lerobot`]: LeRobot datasets as clips through their mapping file (a registry robot or a
//!   URDF given with the dataset): the import into episodes-v1 folders and a suite's conditions.
//! - [`suite`]: evaluation suites in TOML ([`suite::ValidSuite`]): policies, episode datasets,
//!   evaluator settings and CI gates, with errors naming the TOML key and the limit.
//! - [`run_store`]: durable runs and per-item results behind one interface: SQLite (WAL, the
//!   default) or PostgreSQL shared with workers (a work queue under leases), so a killed run resumes
//!   with no lost and no duplicated result.
//! - [`runs`]: evaluation runs (report Sec. 4.6): plan, judge, runner, statistics, gates,
//!   reports and the run manager behind the Evaluation RPCs and `pelican eval`.

pub mod backend;
pub mod components;
pub mod embodiment;
pub mod error;
pub mod evaluator;
pub mod imagination;
pub mod lerobot;
pub mod memory;
pub mod model_version;
pub mod ranking;
pub mod run_store;
pub mod runs;
pub mod selection;
pub mod session;
pub mod suite;
pub mod validation;
pub mod world_model;

pub use error::EngineError;
pub use validation::ValidationError;
