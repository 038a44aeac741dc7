//! Helpers the CLI test modules share.

use std::path::PathBuf;
use std::process::{Command, Output};

/// Runs the `deeprl` binary with `args`.
pub fn deeprl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_deeprl")).args(args).output().expect("the deeprl binary runs")
}

/// The command's standard error, as text.
pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The command's standard output, as text.
pub fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A fresh, empty temporary folder `deeprl-cli-NAME-PID` for one test.
pub fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("deeprl-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}
