//! What every environment builder shares: the keyword options of `gymnasium.make(id, **kwargs)`
//! as string pairs ([`EnvOptions`], checked against the [`EnvOption`]s an environment declares)
//! and [`finish`], which applies the registered time limit.

use std::fmt;

use deeprl_core::wrappers::TimeLimit;
use deeprl_core::{CoreError, Env, Result};
use serde::Serialize;

/// An option (Gymnasium keyword argument) an environment accepts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct EnvOption {
    /// The key, e.g. `map_name`.
    pub key: &'static str,
    /// The default value, as text.
    pub default: &'static str,
    /// What it does.
    pub help: &'static str,
}

impl EnvOption {
    /// An option with its default value and help text.
    pub const fn new(key: &'static str, default: &'static str, help: &'static str) -> Self {
        Self { key, default, help }
    }
}

impl fmt::Display for EnvOption {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} (default {})", self.key, self.default)
    }
}

/// String key/value options for an environment, e.g. `map_name=8x8, is_slippery=false`.
///
/// Builders read them with the typed accessors, which fall back to a default when the key
/// is absent and error (naming the key and value) when the value does not parse.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct EnvOptions {
    pairs: Vec<(String, String)>,
}

impl EnvOptions {
    /// No options.
    pub fn new() -> Self {
        Self::default()
    }

    /// Options from key/value pairs; a key given twice is an error.
    pub fn from_pairs<K: AsRef<str>, V: AsRef<str>>(pairs: &[(K, V)]) -> Result<Self> {
        let mut options = Self::new();
        for (k, v) in pairs {
            options.insert(k.as_ref(), v.as_ref())?;
        }
        Ok(options)
    }

    /// Parses `key=value` pairs separated by commas (`"map_name=8x8,is_slippery=false"`);
    /// the empty string gives no options.
    pub fn parse(text: &str) -> Result<Self> {
        let mut options = Self::new();
        for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (k, v) = item.split_once('=').ok_or_else(|| {
                CoreError::InvalidArgument(format!("environment option `{item}` is not of the form key=value"))
            })?;
            options.insert(k.trim(), v.trim())?;
        }
        Ok(options)
    }

    /// Adds an option; a key already present is an error.
    pub fn insert(&mut self, key: &str, value: &str) -> Result<()> {
        if key.is_empty() {
            return Err(CoreError::InvalidArgument(format!("environment option `={value}` has an empty key")));
        }
        if self.get(key).is_some() {
            return Err(CoreError::InvalidArgument(format!("environment option `{key}` is given twice")));
        }
        self.pairs.push((key.to_string(), value.to_string()));
        Ok(())
    }

    /// The value of `key`, if given.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.pairs.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str())
    }

    /// The keys given, in order.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.pairs.iter().map(|(k, _)| k.as_str())
    }

    /// Whether no option is given.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// The value of `key` as text, or `default`.
    pub fn str_or<'a>(&'a self, key: &str, default: &'a str) -> &'a str {
        self.get(key).unwrap_or(default)
    }

    /// The value of `key` as a boolean (`true`/`false`, `True`/`False`, `1`/`0`), or `default`.
    pub fn bool_or(&self, key: &str, default: bool) -> Result<bool> {
        match self.get(key) {
            None => Ok(default),
            Some("true" | "True" | "1") => Ok(true),
            Some("false" | "False" | "0") => Ok(false),
            Some(v) => Err(bad_value(key, v, "true or false")),
        }
    }

    /// The value of `key` as a finite number, or `default`.
    pub fn f64_or(&self, key: &str, default: f64) -> Result<f64> {
        match self.get(key) {
            None => Ok(default),
            Some(v) => {
                v.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| bad_value(key, v, "a finite number"))
            }
        }
    }

    /// The value of `key` as a non-negative integer, or `default`.
    pub fn usize_or(&self, key: &str, default: usize) -> Result<usize> {
        match self.get(key) {
            None => Ok(default),
            Some(v) => v.parse::<usize>().map_err(|_| bad_value(key, v, "a non-negative integer")),
        }
    }
}

impl fmt::Display for EnvOptions {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let items: Vec<String> = self.pairs.iter().map(|(k, v)| format!("{k}={v}")).collect();
        write!(f, "{}", items.join(","))
    }
}

fn bad_value(key: &str, value: &str, expected: &str) -> CoreError {
    CoreError::InvalidArgument(format!("environment option {key}={value}: expected {expected}"))
}

/// Boxes `env`, wrapped in a `TimeLimit` of its spec's `max_episode_steps` when
/// `time_limit` is set (and the spec has one). Builders end with this, so the wrapper
/// holds the concrete environment and `step` costs one dynamic call.
pub fn finish<E: Env + 'static>(env: E, time_limit: bool) -> Box<dyn Env> {
    match env.spec().max_episode_steps {
        Some(limit) if time_limit => Box::new(TimeLimit::new(env, limit)),
        _ => Box::new(env),
    }
}
