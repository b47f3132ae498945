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
        suite.policies()[0].dirs(),
        vec![PathBuf::from("/suites/data/a")]
    );
    assert_eq!(suite.policies()[1].dirs(), vec![PathBuf::from("/abs/b")]);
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
            "same number of datasets",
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
    assert!(demo.policies()[0].dirs()[0].ends_with("target/demo-data/eval/ckpt_1"));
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

#[test]
fn a_policy_takes_episodes_or_a_lerobot_dataset_and_errors_name_the_key() {
    let lerobot = with(
        "episodes = \"/abs/b\"",
        "lerobot = { dir = \"lr/b\", mapping = \"/maps/franka.toml\" }",
    );
    let suite = parse(&lerobot).unwrap();
    assert_eq!(
        suite.policies()[1].datasets,
        vec![PolicyDataset::LeRobot {
            dir: PathBuf::from("/suites/lr/b"),
            mapping: PathBuf::from("/maps/franka.toml"),
            size: DEFAULT_LEROBOT_SIZE,
        }]
    );
    assert_eq!(suite.total_items(), 8);
    // the canonical text keeps the table and parses to the same suite
    let again = parse(suite.canonical_text()).unwrap();
    assert_eq!(again.sha256(), suite.sha256());
    assert_eq!(again.policies(), suite.policies());
    let sized = parse(&lerobot.replace(
        "mapping = \"/maps/franka.toml\" }",
        "mapping = \"/maps/franka.toml\", size = [96, 64] }",
    ))
    .unwrap();
    let PolicyDataset::LeRobot { size, .. } = &sized.policies()[1].datasets[0] else {
        panic!("a lerobot dataset");
    };
    assert_eq!(*size, (96, 64));
    assert_ne!(sized.sha256(), suite.sha256());
    // a list, one per task, like `episodes`
    let two = with("episodes = \"data/a\"", "episodes = [\"data/a\", \"data/c\"]").replace(
        "episodes = \"/abs/b\"",
        "lerobot = [{ dir = \"b1\", mapping = \"m.toml\" }, { dir = \"b2\", mapping = \"m.toml\" }]",
    );
    let two = parse(&two).unwrap();
    assert_eq!(
        two.policies()[1].dirs(),
        vec![PathBuf::from("/suites/b1"), PathBuf::from("/suites/b2")]
    );
    assert_eq!(two.datasets_per_policy(), 2);

    let cases = [
        (
            with(
                "episodes = \"/abs/b\"",
                "episodes = \"/abs/b\"\nlerobot = { dir = \"b\", mapping = \"m.toml\" }",
            ),
            "policies[1].lerobot",
            "not both",
        ),
        (
            with("episodes = \"/abs/b\"\n", ""),
            "policies[1].episodes",
            "is required",
        ),
        (
            lerobot.replace(
                "reference_success_rate = 0.5",
                "reference_success_rate = 0.5\ndataset_policy = \"x\"",
            ),
            "policies[1].dataset_policy",
            "does not apply to `lerobot`",
        ),
        (
            lerobot.replace("dir = \"lr/b\"", "dir = \"\""),
            "policies[1].lerobot[0].dir",
            "must not be empty",
        ),
        (
            lerobot.replace("mapping = \"/maps/franka.toml\"", "mapping = \"\""),
            "policies[1].lerobot[0].mapping",
            "must not be empty",
        ),
        (
            lerobot.replace(
                "mapping = \"/maps/franka.toml\" }",
                "mapping = \"/maps/franka.toml\", size = [65, 64] }",
            ),
            "policies[1].lerobot[0].size",
            "both even and within [8, 1024], got [65, 64]",
        ),
        (
            lerobot.replace(
                "lerobot = { dir = \"lr/b\", mapping = \"/maps/franka.toml\" }",
                "lerobot = [{ dir = \"b1\", mapping = \"m\" }, { dir = \"b2\", mapping = \"m\" }]",
            ),
            "policies[1].lerobot",
            "policies[0] has 1, this one has 2",
        ),
    ];
    for (text, field, needle) in cases {
        let err = parse(&text).unwrap_err();
        assert_eq!(err.field, field, "{err}");
        assert!(err.reason.contains(needle), "{err}");
    }
    // a wrong key inside the table is named, not "no variant matched"
    let err = parse(&lerobot.replace("dir = \"lr/b\"", "folder = \"lr/b\"")).unwrap_err();
    assert!(err.reason.contains("unknown field `folder`"), "{err}");
    let err = parse(&lerobot.replace(
        "lerobot = { dir = \"lr/b\", mapping = \"/maps/franka.toml\" }",
        "lerobot = \"lr/b\"",
    ))
    .unwrap_err();
    assert!(err.reason.contains("expected a table"), "{err}");
}
