//! Where a run's suite comes from, and how each source is read: suites the operator wrote (a
//! name in the suites folder, a file given to `pelican eval`) resolve relative to their file;
//! a suite a client sends inline may only name folders under the suite root
//! ([`crate::suite::inline`]), so StartEvaluation is not a way to probe the server's disk.

use std::path::{Path, PathBuf};

use crate::error::EngineError;
use crate::suite::{MAX_SUITE_BYTES, ValidSuite, check_identifier};
use crate::validation::FieldPath;

/// Where a run's suite comes from.
#[derive(Debug, Clone)]
pub enum SuiteSource {
    /// `SUITES_DIR/NAME.toml`; relative paths resolve against the suites folder.
    Name(String),
    /// A TOML text from a client; dataset paths must be relative to the suite root and stay
    /// inside it.
    Inline(String),
    /// A file; relative paths resolve against its folder.
    File(PathBuf),
}

impl SuiteSource {
    /// Reads and checks the suite: named suites from `suites_dir`, inline ones under
    /// `inline_root`.
    pub fn load(self, suites_dir: &Path, inline_root: &Path) -> Result<ValidSuite, EngineError> {
        match self {
            SuiteSource::Name(name) => {
                check_identifier(&FieldPath::root("suite_name"), &name)?;
                let path = suites_dir.join(format!("{name}.toml"));
                if !path.is_file() {
                    return Err(EngineError::NotFound {
                        kind: "suite",
                        name: format!("{name} (no {})", path.display()),
                    });
                }
                Ok(ValidSuite::from_file(&path)?)
            }
            SuiteSource::Inline(text) => {
                if text.len() > MAX_SUITE_BYTES {
                    return Err(FieldPath::root("suite_toml")
                        .error(format!(
                            "must be at most {MAX_SUITE_BYTES} bytes, got {}",
                            text.len()
                        ))
                        .into());
                }
                Ok(ValidSuite::parse_inline(&text, inline_root)?)
            }
            SuiteSource::File(path) => Ok(ValidSuite::from_file(&path)?),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runs::RunManagerConfig;
    use crate::suite::OUTSIDE_ROOT;

    fn text(episodes: &str) -> String {
        format!(
            "name = \"s\"\nrobot = \"franka_panda\"\nconditions = 1\n\
             [[policies]]\nname = \"a\"\nepisodes = \"{episodes}\"\n"
        )
    }

    #[test]
    fn the_inline_root_defaults_to_the_data_dir() {
        let config = RunManagerConfig {
            data_dir: PathBuf::from("/srv/pelican/data"),
            ..RunManagerConfig::default()
        };
        assert_eq!(config.inline_root(), Path::new("/srv/pelican/data"));
        let config = RunManagerConfig {
            suite_root: Some(PathBuf::from("/srv/datasets")),
            ..config
        };
        assert_eq!(config.inline_root(), Path::new("/srv/datasets"));
    }

    #[test]
    fn inline_suites_resolve_under_the_root_and_named_ones_beside_their_file() {
        let dir = tempfile::tempdir().unwrap();
        let suites = dir.path().join("suites");
        let root = dir.path().join("root");
        std::fs::create_dir_all(&suites).unwrap();
        std::fs::create_dir_all(&root).unwrap();
        let outside = dir.path().join("elsewhere").display().to_string();
        std::fs::write(suites.join("named.toml"), text(&outside)).unwrap();
        std::fs::write(suites.join("rel.toml"), text("d")).unwrap();

        let inline = SuiteSource::Inline(text("d")).load(&suites, &root).unwrap();
        assert_eq!(inline.policies()[0].dirs(), vec![root.join("d")]);
        let err = SuiteSource::Inline(text(&outside))
            .load(&suites, &root)
            .unwrap_err();
        let EngineError::Invalid(e) = err else {
            panic!("expected INVALID_ARGUMENT, got {err:?}");
        };
        assert_eq!(e.field, "policies[0].episodes[0]");
        assert_eq!(e.reason, OUTSIDE_ROOT);
        // The operator's own files keep absolute paths and resolve relative ones beside them.
        let named = SuiteSource::Name("named".into())
            .load(&suites, &root)
            .unwrap();
        assert_eq!(named.policies()[0].dirs(), vec![PathBuf::from(&outside)]);
        let rel = SuiteSource::File(suites.join("rel.toml"))
            .load(&suites, &root)
            .unwrap();
        assert_eq!(rel.policies()[0].dirs(), vec![suites.join("d")]);
    }
}
