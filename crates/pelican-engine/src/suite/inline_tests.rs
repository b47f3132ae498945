//! The path rule of inline suites: one message for every path outside the root, whatever
//! exists on disk; relative paths under the root resolve as before.

use super::*;

fn text_with(episodes: &str) -> String {
    format!(
        "name = \"inline\"\nrobot = \"franka_panda\"\nconditions = 2\n\
         [[policies]]\nname = \"a\"\nepisodes = \"ok\"\n\
         [[policies]]\nname = \"b\"\nepisodes = {episodes}\n"
    )
}

/// The full error text a client would see for `episodes` of the second policy.
fn refusal(root: &Path, episodes: &str) -> String {
    let err = ValidSuite::parse_inline(&text_with(episodes), root).unwrap_err();
    assert_eq!(err.reason, OUTSIDE_ROOT, "{err}");
    err.to_string()
}

#[test]
fn absolute_paths_get_one_message_whether_or_not_they_exist() {
    let root = tempfile::tempdir().unwrap();
    let outside = tempfile::tempdir().unwrap();
    let existing = outside.path().display().to_string();
    let missing = outside.path().join("no_such_folder").display().to_string();
    let a = refusal(root.path(), &format!("\"{existing}\""));
    let b = refusal(root.path(), &format!("\"{missing}\""));
    assert_eq!(a, b);
    assert!(a.contains("policies[1].episodes[0]"), "{a}");
    assert!(
        !a.contains(&existing),
        "the message must not echo the path: {a}"
    );
    // The same with a root that does not exist: the check is lexical, before any disk access.
    let gone = root.path().join("not_created");
    assert_eq!(refusal(&gone, &format!("\"{existing}\"")), a);
    assert_eq!(refusal(&gone, "\"/\""), a);
}

#[test]
fn parent_components_are_refused_even_when_they_stay_inside() {
    let root = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(root.path().join("a/b")).unwrap();
    let first = refusal(root.path(), "\"..\"");
    for episodes in ["\"../x\"", "\"a/../../x\"", "\"a/b/..\"", "[\"../../etc\"]"] {
        let err = ValidSuite::parse_inline(&text_with(episodes), root.path()).unwrap_err();
        assert_eq!(err.reason, OUTSIDE_ROOT, "{episodes}: {err}");
        assert!(err.field.starts_with("policies[1].episodes["), "{err}");
    }
    assert!(first.contains("`..`"), "{first}");
}

#[test]
fn relative_paths_resolve_under_the_root_present_or_not() {
    let root = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(root.path().join("data/b")).unwrap();
    for (episodes, expect) in [
        ("\"data/b\"", "data/b"),
        ("\"./data/missing\"", "./data/missing"),
        ("\"missing/deeper\"", "missing/deeper"),
    ] {
        let suite = ValidSuite::parse_inline(&text_with(episodes), root.path()).unwrap();
        assert_eq!(suite.policies()[1].dirs(), vec![root.path().join(expect)]);
        assert_eq!(suite.base_dir(), root.path());
    }
    // A root that does not exist yet holds nothing that could escape.
    let gone = root.path().join("not_created");
    let suite = ValidSuite::parse_inline(&text_with("\"data/b\""), &gone).unwrap();
    assert_eq!(suite.policies()[1].dirs(), vec![gone.join("data/b")]);
}

#[test]
fn files_and_stored_runs_keep_absolute_paths() {
    let text = text_with("\"/abs/b\"");
    let suite = ValidSuite::parse(&text, Path::new("/suites")).unwrap();
    assert_eq!(suite.policies()[1].dirs(), vec![PathBuf::from("/abs/b")]);
    assert_eq!(
        suite.policies()[0].dirs(),
        vec![PathBuf::from("/suites/ok")]
    );
}

#[cfg(unix)]
#[test]
fn symlinks_out_of_the_root_get_the_same_message() {
    use std::os::unix::fs::symlink;
    let root = tempfile::tempdir().unwrap();
    let outside = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(outside.path().join("secret")).unwrap();
    std::fs::create_dir_all(root.path().join("inside/real")).unwrap();
    symlink(outside.path(), root.path().join("out")).unwrap();
    symlink(outside.path().join("gone"), root.path().join("dangling")).unwrap();
    symlink(root.path().join("inside"), root.path().join("alias")).unwrap();
    let absolute = refusal(root.path(), &format!("\"{}\"", outside.path().display()));
    for episodes in [
        "\"out\"",
        "\"out/secret\"",
        "\"out/missing\"",
        "\"out/missing/deeper\"",
        "\"dangling\"",
        "\"dangling/x\"",
    ] {
        assert_eq!(refusal(root.path(), episodes), absolute, "{episodes}");
    }
    // A link that stays inside the root is fine, and so is a root reached through a link.
    let suite = ValidSuite::parse_inline(&text_with("\"alias/real\""), root.path()).unwrap();
    assert_eq!(
        suite.policies()[1].dirs(),
        vec![root.path().join("alias/real")]
    );
    let linked_root = outside.path().join("root_link");
    symlink(root.path(), &linked_root).unwrap();
    ValidSuite::parse_inline(&text_with("\"inside/real\""), &linked_root).unwrap();
    assert_eq!(refusal(&linked_root, "\"out/secret\""), absolute);
}

#[test]
fn lerobot_paths_of_an_inline_suite_stay_under_the_root() {
    let root = tempfile::tempdir().unwrap();
    let lerobot = |dir: &str, mapping: &str| {
        text_with("\"data/b\"").replace(
            "episodes = \"data/b\"",
            &format!("lerobot = {{ dir = \"{dir}\", mapping = \"{mapping}\" }}"),
        )
    };
    let ok = ValidSuite::parse_inline(&lerobot("lr/b", "maps/m.toml"), root.path()).unwrap();
    assert_eq!(
        ok.policies()[1].datasets,
        vec![PolicyDataset::LeRobot {
            dir: root.path().join("lr/b"),
            mapping: root.path().join("maps/m.toml"),
            size: DEFAULT_LEROBOT_SIZE,
        }]
    );
    for (text, field) in [
        (
            lerobot("/abs/b", "maps/m.toml"),
            "policies[1].lerobot[0].dir",
        ),
        (
            lerobot("lr/b", "../m.toml"),
            "policies[1].lerobot[0].mapping",
        ),
    ] {
        let err = ValidSuite::parse_inline(&text, root.path()).unwrap_err();
        assert_eq!(err.field, field, "{err}");
        assert_eq!(err.reason, OUTSIDE_ROOT);
    }
}
