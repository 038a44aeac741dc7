//! One meta-learning run by name, as `deeprl meta FAMILY --method METHOD` runs it, returned as
//! a JSON record `{"family", "method", "config", "outcome"}` (the outcome as the CLI's `--json`
//! writes it); the Python package's `deeprl.meta` calls it.

use serde::Serialize;
use serde_json::{Value, json};

use super::maml::{MamlConfig, MetaMethod, meta_train};
use super::maml_rl::{MamlRlConfig, meta_train_navigation};
use super::pearl::{PearlConfig, meta_train_pearl};
use super::rl2::Rl2Config;
use super::sinusoid::SinusoidTasks;
use crate::harness::{HarnessError, Result, load_config};

/// The task families and each one's methods (the first is the default).
pub const FAMILIES: &[(&str, &[&str])] = &[
    ("sinusoid", &["maml", "first_order", "reptile", "pretrained"]),
    ("navigation", &["maml", "first_order", "pretrained", "pearl"]),
    ("bandit", &["rl2"]),
    ("mdp", &["rl2"]),
];

fn record(family: &str, method: &str, config: &impl Serialize, outcome: &impl Serialize) -> Result<Value> {
    let value = |v: serde_json::Result<Value>| v.map_err(|e| HarnessError::InvalidArgument(e.to_string()));
    Ok(json!({
        "family": family,
        "method": method,
        "config": value(serde_json::to_value(config))?,
        "outcome": value(serde_json::to_value(outcome))?,
    }))
}

/// Meta-trains `method` (default: the family's first) on `family` with `seed`, the settings
/// `overrides` (`key=value`, as `--set`) and, if given, `iterations` meta-updates (PEARL:
/// rounds; RL²: PPO iterations). Unknown families, methods and keys are errors naming the
/// choices.
pub fn run_meta_job(
    family: &str,
    method: Option<&str>,
    seed: u64,
    iterations: Option<usize>,
    overrides: &[String],
) -> Result<Value> {
    let Some((_, methods)) = FAMILIES.iter().find(|(name, _)| *name == family) else {
        let names: Vec<&str> = FAMILIES.iter().map(|(n, _)| *n).collect();
        return Err(HarnessError::InvalidArgument(format!(
            "unknown task family `{family}`: the families are: {}",
            names.join(", ")
        )));
    };
    let method = method.unwrap_or(methods[0]);
    if !methods.contains(&method) {
        return Err(HarnessError::InvalidArgument(format!(
            "method `{method}` on the {family} family: one of {}",
            methods.join(", ")
        )));
    }
    let silent = &mut |_: usize, _: f64| {};
    let maml_method = || {
        serde_json::from_value::<MetaMethod>(json!(method)).map_err(|e| HarnessError::InvalidArgument(e.to_string()))
    };
    match (family, method) {
        ("navigation", "pearl") => {
            let mut config: PearlConfig = load_config(None, None, overrides)?;
            config.iterations = iterations.unwrap_or(config.iterations);
            record(family, method, &config, &meta_train_pearl(&config, seed, silent)?)
        }
        ("navigation", _) => {
            let mut config: MamlRlConfig = load_config(None, None, overrides)?;
            config.method = maml_method()?;
            config.iterations = iterations.unwrap_or(config.iterations);
            record(family, method, &config, &meta_train_navigation(&config, seed, silent)?)
        }
        ("sinusoid", _) => {
            let mut config: MamlConfig = load_config(None, None, overrides)?;
            config.method = maml_method()?;
            config.iterations = iterations.unwrap_or(config.iterations);
            record(family, method, &config, &meta_train(&config, &SinusoidTasks, seed, silent)?)
        }
        _ => {
            let mut config = Rl2Config::load(family == "mdp", None, overrides)?;
            config.iterations = iterations.unwrap_or(config.iterations);
            let (_, outcome) = super::rl2::meta_train(&config, seed, silent)?;
            record(family, method, &config, &outcome)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_families_methods_and_keys_are_errors_naming_the_choices() {
        let e = run_meta_job("circles", None, 0, Some(1), &[]).unwrap_err().to_string();
        assert!(e.contains("sinusoid, navigation, bandit, mdp"), "{e}");
        let e = run_meta_job("bandit", Some("pearl"), 0, Some(1), &[]).unwrap_err().to_string();
        assert!(e.contains("one of rl2"), "{e}");
        let e = run_meta_job("navigation", Some("pearl"), 0, Some(1), &["episodes=3".into()]).unwrap_err();
        assert!(e.to_string().contains("episodes"), "{e}");
    }
}
