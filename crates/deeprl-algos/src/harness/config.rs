//! Algorithm configs: defaults, zoo presets, TOML files and `--set key=value` overrides.
//!
//! Every algorithm has a config struct that derives `Serialize`, `Deserialize` and `Default`,
//! carries `#[serde(deny_unknown_fields, default)]` and implements [`AlgoConfig`]. A config is
//! resolved in layers, each overriding the one before:
//!
//! 1. `Config::default()`;
//! 2. a preset table (usually from the zoo, see [`zoo_preset`]);
//! 3. a TOML file given by the user;
//! 4. `--set key=value` assignments (nested keys with dots, values parsed as TOML, a bare word
//!    taken as a string).
//!
//! Every layer is checked against the keys of the serialised default: an unknown key is an
//! error listing the valid keys and the closest match, a value of the wrong type names the key
//! and the type it takes. Then the struct's own [`AlgoConfig::validate`] runs. The resolved
//! config serialises back with [`config_to_toml`] (the run directory's `config.toml`).
//!
//! A field whose default is `None` (an `Option`) does not appear in the serialised default; it
//! is still accepted (serde decides), but it is not listed among the valid keys, so prefer
//! explicit defaults.
//!
//! ```
//! use deeprl_algos::harness::config::{AlgoConfig, ConfigBuilder};
//! use serde::{Deserialize, Serialize};
//!
//! #[derive(Serialize, Deserialize)]
//! #[serde(deny_unknown_fields, default)]
//! struct MyConfig { learning_rate: f64, hidden: Vec<usize> }
//!
//! impl Default for MyConfig {
//!     fn default() -> Self { Self { learning_rate: 1e-3, hidden: vec![64, 64] } }
//! }
//!
//! impl AlgoConfig for MyConfig {
//!     fn validate(&self) -> Result<(), String> {
//!         if self.learning_rate > 0.0 { Ok(()) } else { Err("learning_rate must be positive".into()) }
//!     }
//! }
//!
//! let config: MyConfig = ConfigBuilder::new()?.set("learning_rate=3e-4")?.set("hidden=[32]")?.build()?;
//! assert_eq!(config.learning_rate, 3e-4);
//! assert_eq!(config.hidden, vec![32]);
//! # Ok::<(), deeprl_algos::harness::HarnessError>(())
//! ```

use std::collections::BTreeMap;
use std::marker::PhantomData;
use std::path::Path;

use serde::Serialize;
use serde::de::DeserializeOwned;
use toml::{Table, Value};

use super::error::{HarnessError, Result};

/// What every algorithm config implements.
pub trait AlgoConfig: Serialize + DeserializeOwned + Default {
    /// Checks relations between fields that types cannot express (positive learning rate,
    /// batch size dividing the rollout, ...); the message says which field and why.
    fn validate(&self) -> std::result::Result<(), String>;
}

/// Resolves a config from defaults, presets, files and overrides (see the module docs).
pub struct ConfigBuilder<C> {
    /// The config assembled so far, as TOML.
    table: Table,
    /// The serialised default: the keys and value types the config accepts.
    schema: Table,
    marker: PhantomData<C>,
}

impl<C: AlgoConfig> ConfigBuilder<C> {
    /// Starts from `C::default()`.
    pub fn new() -> Result<Self> {
        let schema = Table::try_from(C::default())
            .map_err(|e| HarnessError::Config(format!("the default config does not serialise to TOML: {e}")))?;
        Ok(Self { table: schema.clone(), schema, marker: PhantomData })
    }

    /// Merges a preset table (e.g. from [`zoo_preset`]) over what is there.
    pub fn preset(mut self, preset: &Table) -> Result<Self> {
        for (key, value) in preset {
            self.assign(&[key.as_str()], value.clone(), None)?;
        }
        Ok(self)
    }

    /// Merges a TOML document; `source` names it in parse errors.
    pub fn toml_str(self, text: &str, source: &str) -> Result<Self> {
        let table: Table = toml::from_str(text).map_err(|e| HarnessError::parse(source, e.to_string()))?;
        self.preset(&table)
    }

    /// Merges a TOML file.
    pub fn file(self, path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| HarnessError::io(path, e))?;
        let source = path.display().to_string();
        self.toml_str(&text, &source)
    }

    /// Applies one `key=value` assignment (`--set`): nested keys with dots, the value parsed as
    /// TOML (numbers, booleans, quoted strings, arrays, inline tables), a bare word taken as a
    /// string. Where the key takes a string, the raw text is used whatever it looks like.
    pub fn set(mut self, assignment: &str) -> Result<Self> {
        let (key, raw) = assignment
            .split_once('=')
            .ok_or_else(|| HarnessError::Config(format!("`--set {assignment}`: expected KEY=VALUE")))?;
        let key = key.trim();
        let raw = raw.trim();
        let path: Vec<&str> = key.split('.').map(str::trim).collect();
        if path.iter().any(|s| s.is_empty()) {
            return Err(HarnessError::Config(format!("`--set {assignment}`: `{key}` is not a valid key")));
        }
        let value = parse_value(raw);
        self.assign(&path, value, Some(raw))?;
        Ok(self)
    }

    /// Applies several `key=value` assignments in order.
    pub fn sets<S: AsRef<str>>(mut self, assignments: &[S]) -> Result<Self> {
        for a in assignments {
            self = self.set(a.as_ref())?;
        }
        Ok(self)
    }

    /// The keys the config accepts, as dotted paths.
    pub fn valid_keys(&self) -> Vec<String> {
        let mut keys = Vec::new();
        collect_keys(&self.schema, "", &mut keys);
        keys
    }

    /// Deserialises the assembled table into `C` and runs [`AlgoConfig::validate`].
    pub fn build(self) -> Result<C> {
        let config = deserialize::<C>(&self.table)?;
        config.validate().map_err(HarnessError::InvalidConfig)?;
        Ok(config)
    }

    fn assign(&mut self, path: &[&str], value: Value, raw: Option<&str>) -> Result<()> {
        let dotted = path.join(".");
        // Walk the schema along the path.
        let mut node = &self.schema;
        let mut leaf: Option<&Value> = None;
        for (i, seg) in path.iter().enumerate() {
            match node.get(*seg) {
                Some(Value::Table(t)) if i + 1 < path.len() => node = t,
                Some(v) if i + 1 == path.len() => leaf = Some(v),
                Some(v) => {
                    return Err(HarnessError::ConfigType {
                        key: path[..=i].join("."),
                        expected: type_name(v).to_string(),
                        found: "a table".into(),
                    });
                }
                // An empty table in the default is an open map (e.g. `HashMap<String, f64>`).
                None if i > 0 && node.is_empty() => return self.insert_unchecked(path, value),
                None => return self.assign_unlisted(path, value, &dotted),
            }
        }
        let Some(expected) = leaf else { return Err(HarnessError::Config("empty key".into())) };
        match (expected, value) {
            (Value::Table(_), Value::Table(t)) => {
                for (k, v) in t {
                    let mut sub: Vec<&str> = path.to_vec();
                    sub.push(k.as_str());
                    self.assign(&sub, v, None)?;
                }
                Ok(())
            }
            (expected, value) => {
                let value = coerce(&dotted, expected, value, raw)?;
                self.insert_unchecked(path, value)
            }
        }
    }

    /// A key not in the serialised default: either an `Option` field that defaults to `None`
    /// (serde accepts it) or an unknown key.
    fn assign_unlisted(&mut self, path: &[&str], value: Value, dotted: &str) -> Result<()> {
        let mut trial = self.table.clone();
        set_path(&mut trial, path, value.clone()).map_err(HarnessError::Config)?;
        match Table::try_into::<C>(trial) {
            Ok(_) => self.insert_unchecked(path, value),
            Err(e) if e.to_string().contains("unknown field") => {
                let valid = self.valid_keys();
                let suggestion = closest_key(dotted, &valid);
                Err(HarnessError::UnknownKey { key: dotted.to_string(), valid, suggestion })
            }
            Err(e) => Err(HarnessError::Config(format!("`{dotted}`: {}", e.to_string().trim()))),
        }
    }

    fn insert_unchecked(&mut self, path: &[&str], value: Value) -> Result<()> {
        set_path(&mut self.table, path, value).map_err(HarnessError::Config)
    }
}

/// Resolves a config in one call: defaults, then `preset`, then `file`, then `overrides`
/// (`key=value` strings), then validation.
pub fn load_config<C: AlgoConfig>(preset: Option<&Table>, file: Option<&Path>, overrides: &[String]) -> Result<C> {
    let mut builder = ConfigBuilder::<C>::new()?;
    if let Some(p) = preset {
        builder = builder.preset(p)?;
    }
    if let Some(f) = file {
        builder = builder.file(f)?;
    }
    builder.sets(overrides)?.build()
}

/// The config as a TOML document (what `config.toml` holds).
pub fn config_to_toml<C: Serialize>(config: &C) -> Result<String> {
    toml::to_string_pretty(config).map_err(|e| HarnessError::Config(format!("config does not serialise to TOML: {e}")))
}

/// Reads a config back from a `config.toml` written by [`config_to_toml`] (checked and
/// validated like any other file).
pub fn read_config<C: AlgoConfig>(path: &Path) -> Result<C> {
    ConfigBuilder::<C>::new()?.file(path)?.build()
}

fn deserialize<C: DeserializeOwned>(table: &Table) -> Result<C> {
    // Going through text gives toml's error messages with the offending line quoted.
    let text = toml::to_string(table).map_err(|e| HarnessError::Config(e.to_string()))?;
    toml::from_str(&text).map_err(|e| HarnessError::Config(e.to_string().trim_end().to_string()))
}

/// Parses the value of a `--set`: TOML if it parses as one value, else the text as a string.
fn parse_value(raw: &str) -> Value {
    let doc = format!("v = {raw}");
    match toml::from_str::<Table>(&doc) {
        Ok(mut t) if t.len() == 1 => t.remove("v").unwrap_or_else(|| Value::String(raw.to_string())),
        _ => Value::String(raw.to_string()),
    }
}

/// Checks `value` against the default's type, converting integers to floats (and, for `--set`,
/// any raw text to a string where a string is expected).
fn coerce(key: &str, expected: &Value, value: Value, raw: Option<&str>) -> Result<Value> {
    let mismatch = |value: &Value| HarnessError::ConfigType {
        key: key.to_string(),
        expected: type_name(expected).to_string(),
        found: describe(value),
    };
    match (expected, value) {
        (Value::Float(_), Value::Integer(i)) => Ok(Value::Float(i as f64)),
        (Value::String(_), Value::String(s)) => Ok(Value::String(s)),
        (Value::String(_), v) => match raw {
            Some(r) => Ok(Value::String(r.to_string())),
            None => Err(mismatch(&v)),
        },
        (Value::Array(proto), Value::Array(items)) => {
            let Some(elem) = proto.first() else { return Ok(Value::Array(items)) };
            items
                .into_iter()
                .enumerate()
                .map(|(i, item)| coerce(&format!("{key}[{i}]"), elem, item, None))
                .collect::<Result<Vec<_>>>()
                .map(Value::Array)
        }
        (e, v) if std::mem::discriminant(e) == std::mem::discriminant(&v) => Ok(v),
        (_, v) => Err(mismatch(&v)),
    }
}

fn set_path(table: &mut Table, path: &[&str], value: Value) -> std::result::Result<(), String> {
    let Some((last, parents)) = path.split_last() else { return Err("empty key".into()) };
    let mut node = table;
    for (i, seg) in parents.iter().enumerate() {
        let entry = node.entry(seg.to_string()).or_insert_with(|| Value::Table(Table::new()));
        node = match entry {
            Value::Table(t) => t,
            other => return Err(format!("`{}` is {}, not a table", path[..=i].join("."), type_name(other))),
        };
    }
    node.insert(last.to_string(), value);
    Ok(())
}

fn collect_keys(table: &Table, prefix: &str, out: &mut Vec<String>) {
    for (k, v) in table {
        let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
        match v {
            Value::Table(t) if !t.is_empty() => collect_keys(t, &path, out),
            _ => out.push(path),
        }
    }
}

fn type_name(v: &Value) -> &'static str {
    match v {
        Value::String(_) => "a string",
        Value::Integer(_) => "an integer",
        Value::Float(_) => "a float",
        Value::Boolean(_) => "a boolean",
        Value::Datetime(_) => "a datetime",
        Value::Array(_) => "an array",
        Value::Table(_) => "a table",
    }
}

fn describe(v: &Value) -> String {
    let mut shown = v.to_string();
    if shown.chars().count() > 40 {
        shown = shown.chars().take(37).collect::<String>() + "...";
    }
    format!("{} ({shown})", type_name(v))
}

/// Edit distance between two strings (insertions, deletions, substitutions), by characters.
pub fn levenshtein(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, ca) in a.chars().enumerate() {
        cur[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != *cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

/// The valid key closest to `key` by edit distance (on the whole dotted path, or on the last
/// segment alone), if it is close enough to be a plausible typo.
pub fn closest_key(key: &str, valid: &[String]) -> Option<String> {
    let last = key.rsplit('.').next().unwrap_or(key);
    valid
        .iter()
        .map(|v| {
            let whole = levenshtein(key, v);
            let tail = levenshtein(last, v.rsplit('.').next().unwrap_or(v)) + 1;
            (whole.min(tail), v)
        })
        .filter(|(d, _)| *d <= 2.max(key.chars().count() / 2))
        .min_by_key(|(d, _)| *d)
        .map(|(_, v)| v.clone())
}

/// Zoo presets compiled into the binary: `(algorithm name, text of zoo/ALGO.toml)`.
///
/// An algorithm author adds a line here, e.g.
/// `("reinforce", include_str!("../../../../zoo/reinforce.toml"))`; the file has one table per
/// environment id (`["CartPole-v1"]`) holding that environment's tuned config keys.
pub const ZOO_FILES: &[(&str, &str)] = &[
    ("reinforce", include_str!("../../../../zoo/reinforce.toml")),
    ("dqn", include_str!("../../../../zoo/dqn.toml")),
    ("naf", include_str!("../../../../zoo/naf.toml")),
    ("cem_q", include_str!("../../../../zoo/cem_q.toml")),
    ("soft_q", include_str!("../../../../zoo/soft_q.toml")),
    ("boot_dqn", include_str!("../../../../zoo/boot_dqn.toml")),
    ("ddpg", include_str!("../../../../zoo/ddpg.toml")),
    ("td3", include_str!("../../../../zoo/td3.toml")),
    ("sac", include_str!("../../../../zoo/sac.toml")),
    ("mbpo", include_str!("../../../../zoo/mbpo.toml")),
    ("diayn", include_str!("../../../../zoo/diayn.toml")),
    ("skew_fit", include_str!("../../../../zoo/skew_fit.toml")),
    ("planet", include_str!("../../../../zoo/planet.toml")),
    ("model_backprop", include_str!("../../../../zoo/model_backprop.toml")),
    ("gps", include_str!("../../../../zoo/gps.toml")),
    ("plato", include_str!("../../../../zoo/plato.toml")),
    ("ppo", include_str!("../../../../zoo/ppo.toml")),
    ("a2c", include_str!("../../../../zoo/a2c.toml")),
    ("trpo", include_str!("../../../../zoo/trpo.toml")),
    ("online_ac", include_str!("../../../../zoo/online_ac.toml")),
    ("bc", include_str!("../../../../zoo/bc.toml")),
    ("dagger", include_str!("../../../../zoo/dagger.toml")),
    ("gail", include_str!("../../../../zoo/gail.toml")),
    ("gcl", include_str!("../../../../zoo/gcl.toml")),
    ("pets", include_str!("../../../../zoo/pets.toml")),
    ("impala", include_str!("../../../../zoo/impala.toml")),
    ("a3c", include_str!("../../../../zoo/a3c.toml")),
    ("apex", include_str!("../../../../zoo/apex.toml")),
    ("r2d2", include_str!("../../../../zoo/r2d2.toml")),
];

/// Parses a zoo file: one table per environment id. `source` names the file in errors.
pub fn parse_zoo(text: &str, source: &str) -> Result<BTreeMap<String, Table>> {
    let doc: Table = toml::from_str(text).map_err(|e| HarnessError::parse(source, e.to_string()))?;
    doc.into_iter()
        .map(|(env, v)| match v {
            Value::Table(t) => Ok((env, t)),
            other => Err(HarnessError::parse(
                source,
                format!("`{env}` should be a table of config keys (`[\"{env}\"]`), found {}", type_name(&other)),
            )),
        })
        .collect()
}

/// The preset for `env_id` in a zoo file's text, if it has one.
pub fn zoo_preset_from(text: &str, source: &str, env_id: &str) -> Result<Option<Table>> {
    Ok(parse_zoo(text, source)?.remove(env_id))
}

/// The compiled-in zoo preset of algorithm `algo` for `env_id`: `Ok(None)` when the algorithm
/// has no zoo file or the file no entry for that environment.
pub fn zoo_preset(algo: &str, env_id: &str) -> Result<Option<Table>> {
    match ZOO_FILES.iter().find(|(name, _)| *name == algo) {
        Some((name, text)) => zoo_preset_from(text, &format!("zoo/{name}.toml"), env_id),
        None => Ok(None),
    }
}

/// The environment ids that algorithm `algo` has compiled-in zoo presets for.
pub fn zoo_envs(algo: &str) -> Result<Vec<String>> {
    match ZOO_FILES.iter().find(|(name, _)| *name == algo) {
        Some((name, text)) => Ok(parse_zoo(text, &format!("zoo/{name}.toml"))?.into_keys().collect()),
        None => Ok(Vec::new()),
    }
}
