//! Golden trajectories recorded from Gymnasium, and replaying them against any [`Env`].
//!
//! A golden file (format: `shared/golden/README.md`) holds episodes that start from a
//! recorded physical state and list the actions taken and what Gymnasium's `step`
//! returned. [`replay_episode`] puts an environment into the recorded state with
//! [`Env::set_state`], applies the same actions and compares observations, rewards and
//! episode flags, returning an [`EpisodeReport`] rather than failing at the first
//! difference, so a caller can show where and by how much a port deviates.
//!
//! Classic-control files carry `state`; MuJoCo files carry `qpos` and `qvel`, which are
//! concatenated into the state (`qpos ++ qvel`).

use std::fmt;
use std::path::Path;

use deeprl_core::{Action, CoreError, Env, Result, Space};
use serde_json::Value;

/// A parsed golden file.
#[derive(Clone, Debug, PartialEq)]
pub struct GoldenFile {
    /// Registered id of the recorded environment, e.g. `CartPole-v1`.
    pub env: String,
    /// Gymnasium version that recorded it, if stated.
    pub gymnasium: Option<String>,
    /// Simulator facts, for MuJoCo recordings.
    pub mujoco: Option<MujocoInfo>,
    /// The recorded episodes.
    pub episodes: Vec<GoldenEpisode>,
}

/// Simulator facts stored with a MuJoCo recording.
#[derive(Clone, Debug, PartialEq)]
pub struct MujocoInfo {
    /// libmujoco version, e.g. `3.17.0`.
    pub version: String,
    /// Simulator steps per environment step.
    pub frame_skip: usize,
    /// Simulator timestep (s).
    pub timestep: f64,
    /// Number of generalised coordinates.
    pub nq: usize,
    /// Number of degrees of freedom.
    pub nv: usize,
    /// Number of actuators.
    pub nu: usize,
    /// The model file, e.g. `half_cheetah.xml`.
    pub xml: String,
}

/// One recorded episode.
#[derive(Clone, Debug, PartialEq)]
pub struct GoldenEpisode {
    /// Physical state right after `reset` (`qpos ++ qvel` for MuJoCo).
    pub state: Vec<f64>,
    /// Observation of that state.
    pub obs0: Vec<f64>,
    /// Actions applied, in order.
    pub actions: Vec<GoldenAction>,
    /// `obs[t]`: observation returned by `step(actions[t])`.
    pub obs: Vec<Vec<f64>>,
    /// `rewards[t]`: reward returned by `step(actions[t])`.
    pub rewards: Vec<f64>,
    /// `terminated[t]`: terminated flag returned by `step(actions[t])`.
    pub terminated: Vec<bool>,
    /// `truncated[t]`: truncated flag returned by `step(actions[t])`.
    pub truncated: Vec<bool>,
}

/// A recorded action: an index for discrete spaces, a list of values for boxes.
#[derive(Clone, Debug, PartialEq)]
pub enum GoldenAction {
    /// A discrete action index.
    Discrete(usize),
    /// A continuous action (stored as JSON numbers, applied as f32).
    Continuous(Vec<f64>),
}

impl GoldenAction {
    /// The action as an element of `space`, or why it cannot be one.
    pub fn to_action(&self, space: &Space) -> std::result::Result<Action, String> {
        match (self, space) {
            (GoldenAction::Discrete(a), Space::Discrete(_)) => Ok(Action::Discrete(*a)),
            (GoldenAction::Continuous(v), Space::Box(_)) => {
                Ok(Action::Continuous(v.iter().map(|x| *x as f32).collect()))
            }
            (GoldenAction::Continuous(v), Space::Discrete(_)) if v.len() == 1 && is_index(v[0]) => {
                Ok(Action::Discrete(v[0] as usize))
            }
            (GoldenAction::Discrete(a), Space::Box(b)) if b.dim() == 1 => Ok(Action::Continuous(vec![*a as f32])),
            (GoldenAction::Continuous(v), Space::MultiDiscrete(_)) if v.iter().all(|x| is_index(*x)) => {
                Ok(Action::MultiDiscrete(v.iter().map(|x| *x as usize).collect()))
            }
            (GoldenAction::Continuous(v), Space::MultiBinary(_)) if v.iter().all(|x| *x == 0.0 || *x == 1.0) => {
                Ok(Action::MultiBinary(v.iter().map(|x| *x == 1.0).collect()))
            }
            (a, s) => Err(format!("recorded action {a} does not fit action space {s}")),
        }
    }
}

fn is_index(x: f64) -> bool {
    x >= 0.0 && x.fract() == 0.0 && x < 1e15
}

impl fmt::Display for GoldenAction {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GoldenAction::Discrete(a) => write!(f, "{a}"),
            GoldenAction::Continuous(v) => write!(f, "{v:?}"),
        }
    }
}

impl GoldenFile {
    /// Reads and parses a golden file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|source| CoreError::Io { path: path.display().to_string(), source })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses a golden file's text; `source` names it in error messages.
    pub fn parse(text: &str, source: &str) -> Result<Self> {
        let err = |reason: String| CoreError::Parse { path: source.to_string(), reason };
        let root: Value = serde_json::from_str(text).map_err(|e| err(format!("not valid JSON: {e}")))?;
        let obj = root.as_object().ok_or_else(|| err("expected a JSON object at the top level".into()))?;
        let env = obj
            .get("env")
            .and_then(Value::as_str)
            .ok_or_else(|| err("missing string field `env` (the environment id)".into()))?
            .to_string();
        let gymnasium = obj.get("gymnasium").and_then(Value::as_str).map(str::to_string);
        let mujoco = match obj.get("mujoco") {
            None => None,
            Some(v) => Some(parse_mujoco_info(obj, v).map_err(err)?),
        };
        let episodes = match obj.get("episodes") {
            Some(Value::Array(eps)) => eps,
            Some(_) => return Err(err("`episodes` must be a list".into())),
            None if obj.contains_key("P") => {
                return Err(err(format!(
                    "`{env}` holds a transition table (`P`), not recorded episodes; there is nothing to replay"
                )));
            }
            None => return Err(err("missing field `episodes`".into())),
        };
        let episodes = episodes
            .iter()
            .enumerate()
            .map(|(i, ep)| parse_episode(ep, mujoco.as_ref()).map_err(|e| err(format!("episodes[{i}]: {e}"))))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { env, gymnasium, mujoco, episodes })
    }

    /// The comparison tolerance the recording calls for ([`Tolerance::MUJOCO`] for MuJoCo
    /// files, [`Tolerance::CLASSIC`] otherwise).
    pub fn tolerance(&self) -> Tolerance {
        if self.mujoco.is_some() { Tolerance::MUJOCO } else { Tolerance::CLASSIC }
    }
}

fn parse_mujoco_info(obj: &serde_json::Map<String, Value>, version: &Value) -> std::result::Result<MujocoInfo, String> {
    let uint = |k: &str| {
        obj.get(k).and_then(Value::as_u64).map(|v| v as usize).ok_or_else(|| format!("missing integer field `{k}`"))
    };
    Ok(MujocoInfo {
        version: version.as_str().ok_or("`mujoco` must be a version string")?.to_string(),
        frame_skip: uint("frame_skip")?,
        timestep: obj.get("timestep").and_then(Value::as_f64).ok_or("missing number field `timestep`")?,
        nq: uint("nq")?,
        nv: uint("nv")?,
        nu: uint("nu")?,
        xml: obj.get("xml").and_then(Value::as_str).ok_or("missing string field `xml`")?.to_string(),
    })
}

fn field<'a>(ep: &'a serde_json::Map<String, Value>, key: &str) -> std::result::Result<&'a Value, String> {
    ep.get(key).ok_or_else(|| format!("missing field `{key}`"))
}

fn numbers(v: &Value, what: &str) -> std::result::Result<Vec<f64>, String> {
    let list = v.as_array().ok_or_else(|| format!("`{what}` must be a list of numbers"))?;
    list.iter()
        .enumerate()
        .map(|(i, x)| x.as_f64().ok_or_else(|| format!("`{what}[{i}]` must be a number, found {x}")))
        .collect()
}

fn list<'a>(v: &'a Value, what: &str) -> std::result::Result<&'a Vec<Value>, String> {
    v.as_array().ok_or_else(|| format!("`{what}` must be a list"))
}

fn parse_episode(ep: &Value, mujoco: Option<&MujocoInfo>) -> std::result::Result<GoldenEpisode, String> {
    let ep = ep.as_object().ok_or("an episode must be a JSON object")?;
    let state = match (ep.get("state"), ep.get("qpos"), ep.get("qvel")) {
        (Some(s), _, _) => numbers(s, "state")?,
        (None, Some(qpos), Some(qvel)) => {
            let (qpos, qvel) = (numbers(qpos, "qpos")?, numbers(qvel, "qvel")?);
            if let Some(m) = mujoco
                && (qpos.len() != m.nq || qvel.len() != m.nv)
            {
                return Err(format!(
                    "qpos/qvel have {}/{} values but the file says nq = {}, nv = {}",
                    qpos.len(),
                    qvel.len(),
                    m.nq,
                    m.nv
                ));
            }
            qpos.into_iter().chain(qvel).collect()
        }
        _ => return Err("missing the initial state (`state`, or `qpos` and `qvel`)".into()),
    };
    let obs0 = numbers(field(ep, "obs0")?, "obs0")?;
    let actions = list(field(ep, "actions")?, "actions")?
        .iter()
        .enumerate()
        .map(|(t, a)| parse_action(a).map_err(|e| format!("actions[{t}]: {e}")))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let obs = list(field(ep, "obs")?, "obs")?
        .iter()
        .enumerate()
        .map(|(t, o)| numbers(o, &format!("obs[{t}]")))
        .collect::<std::result::Result<Vec<_>, _>>()?;
    let rewards = numbers(field(ep, "rewards")?, "rewards")?;
    let flags = |key: &str| -> std::result::Result<Vec<bool>, String> {
        list(field(ep, key)?, key)?
            .iter()
            .enumerate()
            .map(|(t, x)| x.as_bool().ok_or_else(|| format!("`{key}[{t}]` must be true or false, found {x}")))
            .collect()
    };
    let terminated = flags("terminated")?;
    let truncated = flags("truncated")?;
    let n = actions.len();
    for (name, len) in [
        ("obs", obs.len()),
        ("rewards", rewards.len()),
        ("terminated", terminated.len()),
        ("truncated", truncated.len()),
    ] {
        if len != n {
            return Err(format!("`{name}` has {len} entries but `actions` has {n}"));
        }
    }
    if let Some(t) = obs.iter().position(|o| o.len() != obs0.len()) {
        return Err(format!("`obs[{t}]` has {} values but `obs0` has {}", obs[t].len(), obs0.len()));
    }
    Ok(GoldenEpisode { state, obs0, actions, obs, rewards, terminated, truncated })
}

fn parse_action(a: &Value) -> std::result::Result<GoldenAction, String> {
    match a {
        Value::Number(n) => match n.as_u64() {
            Some(i) => Ok(GoldenAction::Discrete(i as usize)),
            None => Err(format!("a scalar action must be a non-negative integer, found {n}")),
        },
        Value::Array(_) => Ok(GoldenAction::Continuous(numbers(a, "action")?)),
        other => Err(format!("expected an integer or a list of numbers, found {other}")),
    }
}

/// How close a replay must come to the recording.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    /// Largest allowed difference of any observation coordinate, relative to
    /// `max(1, |recorded value|)` (absolute for values within ±1). Observations are f32, whose
    /// rounding alone is 6e-8 of a value: an absolute bound would fail Humanoid's `cfrc_ext`
    /// values near 1,000 on rounding, a relative one does not.
    pub obs_rel: f64,
    /// Largest allowed reward difference, relative to `max(1, |recorded reward|)`.
    pub reward_rel: f64,
}

impl Tolerance {
    /// Classic control: observations to 1e-5, rewards to 1e-6.
    pub const CLASSIC: Tolerance = Tolerance { obs_rel: 1e-5, reward_rel: 1e-6 };
    /// MuJoCo: observations and rewards to 1e-6 (the f64 simulator state itself matches to
    /// 1e-13; this compares the f32 observations every caller sees).
    pub const MUJOCO: Tolerance = Tolerance { obs_rel: 1e-6, reward_rel: 1e-6 };
}

impl fmt::Display for Tolerance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "observations within {:e} and rewards within {:e}, relative to max(1, |recorded value|)",
            self.obs_rel, self.reward_rel
        )
    }
}

/// How a replayed episode compares with its recording.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeReport {
    /// Steps in the recording.
    pub recorded_steps: usize,
    /// Steps replayed (fewer than recorded if the environment ended the episode early).
    pub replayed_steps: usize,
    /// Largest deviation of the observation written by `set_state` from `obs0`, relative to
    /// `max(1, |recorded|)`.
    pub obs0_deviation: f64,
    /// Largest deviation of any observation coordinate relative to `max(1, |recorded|)`,
    /// `obs0` included (infinite where the replay produced NaN).
    pub max_obs_deviation: f64,
    /// Where it occurred: `(step, coordinate)`, with `step = None` for `obs0`.
    pub max_obs_deviation_at: Option<(Option<usize>, usize)>,
    /// Steps whose observation deviates by more than the tolerance.
    pub obs_mismatches: Vec<usize>,
    /// Largest reward error, relative to `max(1, |recorded reward|)`.
    pub max_reward_error: f64,
    /// Steps whose reward deviates by more than the tolerance.
    pub reward_mismatches: Vec<usize>,
    /// Steps whose `terminated` flag differs.
    pub terminated_mismatches: Vec<usize>,
    /// Steps whose `truncated` flag differs.
    pub truncated_mismatches: Vec<usize>,
    /// The tolerance the comparison used.
    pub tolerance: Tolerance,
}

impl EpisodeReport {
    /// Whether every step matched within the tolerance and the whole recording was replayed.
    pub fn passed(&self) -> bool {
        self.replayed_steps == self.recorded_steps
            && self.obs0_deviation <= self.tolerance.obs_rel
            && self.obs_mismatches.is_empty()
            && self.reward_mismatches.is_empty()
            && self.terminated_mismatches.is_empty()
            && self.truncated_mismatches.is_empty()
    }
}

fn first_few(steps: &[usize]) -> String {
    let shown: Vec<String> = steps.iter().take(5).map(usize::to_string).collect();
    let more = if steps.len() > 5 { format!(", ... ({} in all)", steps.len()) } else { String::new() };
    format!("{}{more}", shown.join(", "))
}

impl fmt::Display for EpisodeReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let verdict = if self.passed() { "ok" } else { "MISMATCH" };
        write!(
            f,
            "{verdict}: {}/{} steps, max obs error {:.3e}",
            self.replayed_steps, self.recorded_steps, self.max_obs_deviation
        )?;
        match self.max_obs_deviation_at {
            Some((Some(t), i)) => write!(f, " (step {t}, coordinate {i})")?,
            Some((None, i)) => write!(f, " (obs0, coordinate {i})")?,
            None => {}
        }
        write!(f, ", max reward error {:.3e}", self.max_reward_error)?;
        for (what, steps) in [
            ("observation", &self.obs_mismatches),
            ("reward", &self.reward_mismatches),
            ("terminated", &self.terminated_mismatches),
            ("truncated", &self.truncated_mismatches),
        ] {
            if !steps.is_empty() {
                write!(f, "; {what} differs at steps {}", first_few(steps))?;
            }
        }
        if self.replayed_steps < self.recorded_steps {
            write!(f, "; the environment ended the episode after {} steps", self.replayed_steps)?;
        }
        Ok(())
    }
}

/// Largest deviation of `ours` from `recorded`, relative to `max(1, |recorded|)`, and its
/// coordinate; NaN counts as infinite.
fn deviation(ours: &[f32], recorded: &[f64]) -> (f64, usize) {
    let mut worst = (0.0, 0);
    for (i, (o, r)) in ours.iter().zip(recorded).enumerate() {
        let d = (f64::from(*o) - r).abs() / r.abs().max(1.0);
        let d = if d.is_nan() { f64::INFINITY } else { d };
        if d > worst.0 {
            worst = (d, i);
        }
    }
    worst
}

/// Replays one recorded episode on `env`: `reset`, `set_state` to the recorded state,
/// then the recorded actions (discrete ones as [`Action`]s, continuous ones in f64 through
/// [`Env::step_f64_into`]), comparing
/// everything `step` returns.
///
/// Errors if the environment cannot set its state, if the recording does not fit the
/// environment's spaces, or if `step` itself fails; differences in values are reported,
/// not errors.
pub fn replay_episode<E: Env + ?Sized>(
    env: &mut E,
    episode: &GoldenEpisode,
    tolerance: Tolerance,
) -> Result<EpisodeReport> {
    let id = env.spec().id.clone();
    replay_episode_with(env, episode, tolerance, |env, t, recorded, obs| {
        // Continuous actions go in at the recording's f64 precision (see `Env::step_f64_into`).
        if let (GoldenAction::Continuous(values), Space::Box(_)) = (recorded, env.action_space()) {
            return env.step_f64_into(values, obs);
        }
        let action = recorded
            .to_action(env.action_space())
            .map_err(|e| CoreError::InvalidArgument(format!("golden episode for {id}, step {t}: {e}")))?;
        env.step_into(&action, obs)
    })
}

/// [`replay_episode`] with a caller-supplied way to apply recorded action number `t`
/// (`step(env, t, action, obs)`), e.g. to apply continuous actions in f64 precision
/// through an environment's own method where float32 rounding of the recorded values
/// would be amplified by chaotic dynamics.
pub fn replay_episode_with<E, F>(
    env: &mut E,
    episode: &GoldenEpisode,
    tolerance: Tolerance,
    mut step: F,
) -> Result<EpisodeReport>
where
    E: Env + ?Sized,
    F: FnMut(&mut E, usize, &GoldenAction, &mut [f32]) -> Result<deeprl_core::StepOutcome>,
{
    let dim = env.observation_space().flat_dim();
    if episode.obs0.len() != dim {
        return Err(CoreError::InvalidArgument(format!(
            "golden episode for {}: observations have {} values, the environment's have {dim}",
            env.spec().id,
            episode.obs0.len()
        )));
    }
    let mut obs = vec![0.0f32; dim];
    env.reset_into(None, &mut obs)?;
    env.set_state(&episode.state, &mut obs)?;
    let (obs0_deviation, coord) = deviation(&obs, &episode.obs0);
    let mut report = EpisodeReport {
        recorded_steps: episode.actions.len(),
        replayed_steps: 0,
        obs0_deviation,
        max_obs_deviation: obs0_deviation,
        max_obs_deviation_at: (obs0_deviation > 0.0).then_some((None, coord)),
        obs_mismatches: Vec::new(),
        max_reward_error: 0.0,
        reward_mismatches: Vec::new(),
        terminated_mismatches: Vec::new(),
        truncated_mismatches: Vec::new(),
        tolerance,
    };
    for (t, recorded) in episode.actions.iter().enumerate() {
        let outcome = step(env, t, recorded, &mut obs)?;
        report.replayed_steps = t + 1;
        let (d, coord) = deviation(&obs, &episode.obs[t]);
        if d > report.max_obs_deviation {
            report.max_obs_deviation = d;
            report.max_obs_deviation_at = Some((Some(t), coord));
        }
        if d > tolerance.obs_rel {
            report.obs_mismatches.push(t);
        }
        let expected = episode.rewards[t];
        let err = (outcome.reward - expected).abs() / expected.abs().max(1.0);
        let err = if err.is_nan() { f64::INFINITY } else { err };
        report.max_reward_error = report.max_reward_error.max(err);
        if err > tolerance.reward_rel {
            report.reward_mismatches.push(t);
        }
        if outcome.terminated != episode.terminated[t] {
            report.terminated_mismatches.push(t);
        }
        if outcome.truncated != episode.truncated[t] {
            report.truncated_mismatches.push(t);
        }
        if outcome.done() {
            break;
        }
    }
    Ok(report)
}

/// Replays every episode of `file` on `env` with the file's tolerance.
///
/// Errors if the file records another environment than `env.spec().id`, or as
/// [`replay_episode`] does.
pub fn replay_file<E: Env + ?Sized>(env: &mut E, file: &GoldenFile) -> Result<Vec<EpisodeReport>> {
    if env.spec().id != file.env {
        return Err(CoreError::InvalidArgument(format!(
            "the golden file records {}, but the environment is {}",
            file.env,
            env.spec().id
        )));
    }
    file.episodes.iter().map(|ep| replay_episode(env, ep, file.tolerance())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const TINY: &str = r#"{"env": "X-v0", "episodes": [{"state": [0.5], "obs0": [0.5],
        "actions": [1, 0], "obs": [[0.6], [0.7]], "rewards": [1.0, 1.0],
        "terminated": [false, true], "truncated": [false, false]}]}"#;

    #[test]
    fn parses_classic_and_mujoco_layouts() {
        let f = GoldenFile::parse(TINY, "tiny").unwrap();
        assert_eq!(f.env, "X-v0");
        assert_eq!(f.episodes[0].actions, vec![GoldenAction::Discrete(1), GoldenAction::Discrete(0)]);
        assert_eq!(f.tolerance(), Tolerance::CLASSIC);
        let mj = r#"{"env": "M-v5", "mujoco": "3.17.0", "frame_skip": 5, "timestep": 0.01, "nq": 2, "nv": 1,
            "nu": 1, "xml": "m.xml", "episodes": [{"qpos": [1.0, 2.0], "qvel": [3.0], "obs0": [0.0],
            "actions": [[0.5]], "obs": [[1.0]], "rewards": [0.1], "terminated": [false], "truncated": [false]}]}"#;
        let f = GoldenFile::parse(mj, "mj").unwrap();
        assert_eq!(f.episodes[0].state, vec![1.0, 2.0, 3.0]);
        assert_eq!(f.episodes[0].actions, vec![GoldenAction::Continuous(vec![0.5])]);
        assert_eq!(f.mujoco.as_ref().map(|m| m.frame_skip), Some(5));
        assert_eq!(f.tolerance(), Tolerance::MUJOCO);
    }

    #[test]
    fn malformed_files_name_the_problem() {
        let cases = [
            ("{", "not valid JSON"),
            (r#"{"episodes": []}"#, "`env`"),
            (r#"{"env": "X", "P": {}}"#, "transition table"),
            (&TINY.replace("\"rewards\": [1.0, 1.0]", "\"rewards\": [1.0]"), "`rewards` has 1 entries"),
            (&TINY.replace("[1, 0]", "[1, -2]"), "episodes[0]: actions[1]"),
            (&TINY.replace("\"state\": [0.5], ", ""), "initial state"),
            (&TINY.replace("[false, true]", "[false, 1]"), "`terminated[1]`"),
        ];
        for (text, needle) in cases {
            let msg = GoldenFile::parse(text, "bad.json").unwrap_err().to_string();
            assert!(msg.contains(needle) && msg.contains("bad.json"), "{msg:?} should mention {needle:?}");
        }
    }

    #[test]
    fn actions_convert_to_the_space_kind() {
        let box1 = Space::Box(deeprl_core::BoxSpace::uniform(-1.0, 1.0, &[1]));
        assert_eq!(GoldenAction::Continuous(vec![0.25]).to_action(&box1), Ok(Action::Continuous(vec![0.25])));
        assert_eq!(GoldenAction::Discrete(2).to_action(&Space::Discrete(3)), Ok(Action::Discrete(2)));
        assert!(GoldenAction::Continuous(vec![0.5, 0.5]).to_action(&Space::Discrete(3)).is_err());
    }
}
