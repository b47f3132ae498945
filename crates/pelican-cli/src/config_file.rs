//! `pelican serve --config FILE`: a TOML file whose keys are the long flags of `serve`
//! (`addr = "0.0.0.0:50051"`, `world_model = "models/demo/world_model"`, `no_default_models =
//! true`; `-` or `_` both work). The file's settings are spliced into the command line before
//! the flags typed after `serve`, so a flag on the command line overrides the file, and every
//! flag is settable in the file without a second definition that could drift from clap's.

use std::ffi::OsString;
use std::path::PathBuf;

use crate::error::CliError;

/// Expands `serve --config FILE` (or `--config=FILE`; `worker` takes the same file) into
/// flags; other commands pass through.
pub fn expand(args: Vec<OsString>) -> Result<Vec<OsString>, CliError> {
    let Some(serve) = args.iter().position(|a| a == "serve" || a == "worker") else {
        return Ok(args);
    };
    let mut rest: Vec<OsString> = args[serve + 1..].to_vec();
    let mut file = None;
    let mut i = 0;
    while i < rest.len() {
        let arg = rest[i].to_string_lossy().into_owned();
        if arg == "--config" {
            let path = rest.get(i + 1).ok_or_else(|| CliError::Input {
                path: PathBuf::from("--config"),
                reason: "needs a file".into(),
            })?;
            file = Some(PathBuf::from(path));
            rest.drain(i..i + 2);
        } else if let Some(path) = arg.strip_prefix("--config=") {
            file = Some(PathBuf::from(path));
            rest.remove(i);
        } else {
            i += 1;
        }
    }
    let Some(file) = file else {
        return Ok(args);
    };
    let text = std::fs::read_to_string(&file).map_err(|source| CliError::Read {
        path: file.clone(),
        source,
    })?;
    let from_file = flags(&text).map_err(|reason| CliError::Input { path: file, reason })?;
    let mut out: Vec<OsString> = args[..=serve].to_vec();
    out.extend(from_file);
    out.extend(rest);
    Ok(out)
}

/// TOML table -> `--flag value` pairs (booleans: the bare flag when true; arrays: repeated).
fn flags(text: &str) -> Result<Vec<OsString>, String> {
    let table: toml::Table = text.parse().map_err(|e: toml::de::Error| e.to_string())?;
    let mut out = Vec::new();
    for (key, value) in table {
        if key == "config" {
            return Err("`config` cannot name another file".into());
        }
        let flag = format!("--{}", key.replace('_', "-"));
        let mut push = |v: &toml::Value| -> Result<(), String> {
            match v {
                toml::Value::String(s) => out.extend([flag.clone().into(), s.into()]),
                toml::Value::Integer(n) => out.extend([flag.clone().into(), n.to_string().into()]),
                toml::Value::Float(x) => out.extend([flag.clone().into(), x.to_string().into()]),
                toml::Value::Boolean(true) => out.push(flag.clone().into()),
                toml::Value::Boolean(false) => {}
                other @ (toml::Value::Datetime(_)
                | toml::Value::Array(_)
                | toml::Value::Table(_)) => {
                    return Err(format!("`{key}`: unsupported value {other}"));
                }
            }
            Ok(())
        };
        if let toml::Value::Array(items) = &value {
            items.iter().try_for_each(&mut push)?;
        } else {
            push(&value)?;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn os(v: &[&str]) -> Vec<OsString> {
        v.iter().map(OsString::from).collect()
    }

    #[test]
    fn file_settings_come_before_command_line_flags() {
        let dir = std::env::temp_dir().join(format!("pelican-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("serve.toml");
        std::fs::write(
            &file,
            "addr = \"0.0.0.0:1\"\nno_default_models = true\nevaluator_batch = 4\nmetrics-addr = \"127.0.0.1:9\"\nlog_format = \"json\"\n",
        )
        .unwrap();
        let args = os(&[
            "pelican",
            "serve",
            "--config",
            file.to_str().unwrap(),
            "--addr",
            "127.0.0.1:2",
        ]);
        let out = expand(args).unwrap();
        let text: Vec<String> = out
            .iter()
            .map(|a| a.to_string_lossy().into_owned())
            .collect();
        assert_eq!(&text[..2], ["pelican", "serve"]);
        // The command line's --addr comes last, so it wins (clap: last occurrence).
        assert_eq!(&text[text.len() - 2..], ["--addr", "127.0.0.1:2"]);
        assert!(text.windows(2).any(|w| w == ["--evaluator-batch", "4"]));
        assert!(text.contains(&"--no-default-models".to_string()));
        assert!(
            text.windows(2)
                .any(|w| w == ["--metrics-addr", "127.0.0.1:9"])
        );
        assert!(!text.contains(&"--config".to_string()));
    }

    #[test]
    fn bad_files_are_named() {
        assert!(flags("addr = [").is_err());
        assert!(flags("config = \"x\"").unwrap_err().contains("config"));
        assert!(flags("x = { a = 1 }").unwrap_err().contains("`x`"));
        let passthrough = os(&["pelican", "rank", "--config", "x"]);
        assert_eq!(expand(passthrough.clone()).unwrap(), passthrough);
    }
}
