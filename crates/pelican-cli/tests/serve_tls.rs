//! `pelican serve --tls-*`: unusable PEM files stop the server at start-up with an error that
//! names the file, also when the flags come from `serve --config FILE`.

use std::path::Path;
use std::process::Command;

fn serve(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_pelican"))
        .args(["serve", "--no-default-models", "--addr", "127.0.0.1:0"])
        .args(args)
        .output()
        .expect("run pelican");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn bad_tls_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing-cert.pem");
    let key = dir.path().join("server.key");
    std::fs::write(&key, "not a key").unwrap();
    let (code, stderr) = serve(&["--tls-cert", path(&missing), "--tls-key", path(&key)]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("missing-cert.pem"), "{stderr}");
    assert!(stderr.contains("certificate chain"), "{stderr}");

    // The key alone is refused by the flag parser.
    let (code, stderr) = serve(&["--tls-key", path(&key)]);
    assert_ne!(code, 0, "{stderr}");
    assert!(stderr.contains("--tls-cert"), "{stderr}");

    // Through a config file: a certificate that is really a key is named.
    let cert = dir.path().join("server.pem");
    std::fs::write(
        &cert,
        "-----BEGIN PRIVATE KEY-----\nAAAA\n-----END PRIVATE KEY-----\n",
    )
    .unwrap();
    let config = dir.path().join("serve.toml");
    std::fs::write(
        &config,
        format!("tls_cert = {:?}\ntls_key = {:?}\n", path(&cert), path(&key)),
    )
    .unwrap();
    let (code, stderr) = serve(&["--config", path(&config)]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("server.pem"), "{stderr}");
    assert!(stderr.contains("BEGIN CERTIFICATE"), "{stderr}");
}
