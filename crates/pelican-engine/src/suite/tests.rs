//! Suite parsing: every key checked, errors naming the key, the canonical identity.

use super::*;

const SUITE: &str = r#"
# A comment that does not change the hash.
name = "demo"
robot = "franka_panda"
conditions = 4
tau_succ = 0.6
seed = 3

[bootstrap]
resamples = 500

[[policies]]
name = "a"
episodes = "data/a"

[[policies]]
name = "b"
episodes = "/abs/b"
reference_success_rate = 0.5

[[gates]]
kind = "no_regression"
candidate = "b"
baseline = "a"

[[gates]]
kind = "min_rank_agreement"
metric = "kendall"
min = 0.5
"#;

fn parse(text: &str) -> Result<ValidSuite, ValidationError> {
    ValidSuite::parse(text, Path::new("/suites"))
}

fn with(replace: &str, by: &str) -> String {
    assert!(SUITE.contains(replace), "{replace}");
    SUITE.replacen(replace, by, 1)
}

#[test]
fn parses_defaults_paths_and_gates() {
    let suite = parse(SUITE).unwrap();
    assert_eq!(suite.name(), "demo");
    assert_eq!(suite.conditions(), 4);
    assert_eq!(suite.total_items(), 8);
    assert_eq!(suite.lambda(), None);
    assert_eq!(suite.tau_succ(), Some(0.6));
    assert_eq!(
        suite.bootstrap(),
        BootstrapConfig {
            resamples: 500,
            confidence: 0.95,
            seed: 3
        }
    );
    assert_eq!(
        suite.policies()[0].episodes,
        vec![PathBuf::from("/suites/data/a")]
    );
    assert_eq!(suite.policies()[1].episodes, vec![PathBuf::from("/abs/b")]);
    assert_eq!(suite.gates()[0].name, "no_regression(b vs a)");
    assert_eq!(
        suite.gates()[0].gate,
        Gate::NoRegression {
            candidate: 1,
            baseline: 0,
            confidence: 0.95
        }
    );
    assert_eq!(
        suite.gates()[1].gate,
        Gate::MinRankAgreement {
            metric: RankMetric::Kendall,
            min: 0.5
        }
    );
    assert_eq!(suite.sha256().len(), 64);
}

#[test]
fn hash_ignores_layout_but_not_values() {
    let a = parse(SUITE).unwrap();
    let reformatted = SUITE
        .replace("# A comment that does not change the hash.\n", "")
        .replace("conditions = 4", "conditions    =    4   # four");
    let b = parse(&reformatted).unwrap();
    assert_eq!(a.sha256(), b.sha256());
    assert_eq!(a.canonical_text(), b.canonical_text());
    let c = parse(&with("seed = 3", "seed = 4")).unwrap();
    assert_ne!(a.sha256(), c.sha256());
    // The canonical text is itself a valid suite with the same hash.
    let again = parse(a.canonical_text()).unwrap();
    assert_eq!(again.sha256(), a.sha256());
}

#[test]
fn errors_name_the_key_and_the_limit() {
    let cases = [
        (
            with("conditions = 4", "conditions = 0"),
            "conditions",
            "[1, 10000]",
        ),
        (
            with("tau_succ = 0.6", "tau_succ = 1.5"),
            "tau_succ",
            "[0, 1]",
        ),
        (
            with("resamples = 500", "resamples = 0"),
            "bootstrap.resamples",
            "[1, 100000]",
        ),
        (
            with(
                "reference_success_rate = 0.5",
                "reference_success_rate = -0.1",
            ),
            "policies[1].reference_success_rate",
            "[0, 1]",
        ),
        (
            with("name = \"b\"", "name = \"a\""),
            "policies[1].name",
            "unique",
        ),
        (
            with("baseline = \"a\"", "baseline = \"z\""),
            "gates[0].baseline",
            "must name a policy",
        ),
        (
            with("metric = \"kendall\"", "metric = \"tau\""),
            "gates[1].metric",
            "\"spearman\", \"kendall\" or \"pearson\"",
        ),
        (with("min = 0.5", "min = 2.0"), "gates[1].min", "[-1, 1]"),
        (
            with("min = 0.5", "min = 0.5\nmax = 0.1"),
            "gates[1].max",
            "not a key of a `min_rank_agreement` gate",
        ),
        (
            with("kind = \"no_regression\"", "kind = \"nope\""),
            "gates[0].kind",
            "must be no_regression",
        ),
        (
            with("name = \"demo\"", "name = \"../x\""),
            "name",
            "only letters",
        ),
        (
            with(
                "episodes = \"/abs/b\"",
                "episodes = [\"/abs/b\", \"/abs/c\"]",
            ),
            "policies[1].episodes",
            "same number of dataset folders",
        ),
    ];
    for (text, field, needle) in cases {
        let err = parse(&text).unwrap_err();
        assert_eq!(err.field, field, "{err}");
        assert!(err.reason.contains(needle), "{err}");
    }
    let err = parse(&with("seed = 3", "seed = 3\nsede = 4")).unwrap_err();
    assert_eq!(err.field, "suite");
    assert!(err.reason.contains("unknown field `sede`"), "{err}");
    let err = parse("name = ").unwrap_err();
    assert_eq!(err.field, "suite");
    assert!(err.reason.contains("invalid TOML"), "{err}");
}

#[test]
fn the_example_suites_parse() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../eval_suites");
    let demo = ValidSuite::from_file(&dir.join("demo_pick_place.toml")).unwrap();
    assert_eq!(demo.name(), "demo_pick_place");
    assert_eq!(demo.policies().len(), 5);
    assert_eq!(demo.total_items(), 150);
    assert_eq!(demo.gates().len(), 4);
    assert!(demo.policies()[0].episodes[0].ends_with("target/demo-data/eval/ckpt_1"));
}

#[test]
fn ranking_gates_need_two_policies() {
    let text = r#"
name = "one"
robot = "franka_panda"
conditions = 2
[[policies]]
name = "a"
episodes = "d"
[[gates]]
kind = "max_mmrv"
max = 0.1
"#;
    let err = parse(text).unwrap_err();
    assert_eq!(err.field, "gates[0].kind");
    assert!(err.reason.contains("at least 2"), "{err}");
}
