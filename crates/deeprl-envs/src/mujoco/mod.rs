//! MuJoCo continuous-control tasks, exactly as Gymnasium 1.4.0's `mujoco/*_v5.py` over
//! libmujoco 3.17.0 (feature `mujoco`).
//!
//! Each task drives the simulator through the same model XML (vendored from Gymnasium, in
//! `assets/mujoco/`), frame skip, observation layout, reward terms and termination rules as
//! Gymnasium's v5 environment, so that starting from the same `(qpos, qvel)` and applying
//! the same actions reproduces Gymnasium's observations and rewards to floating-point
//! rounding. Only the reset noise differs in its random stream (a seeded
//! [`DeepRng`] instead of NumPy's generator); its distribution is Gymnasium's.
//!
//! All nine tasks are one generic environment, [`MujocoEnv<T>`], over a [`MujocoTask`]
//! that holds the v5 keyword arguments (`ctrl_cost_weight`, `reset_noise_scale`, ...) as
//! public fields. The physical state ([`Env::state`]) is `qpos ++ qvel`;
//! [`Env::set_state`] restores it the way Gymnasium's `reset` sets it (fresh simulator
//! data, then `mj_forward`), so a planner's copy-and-restore is deterministic;
//! [`Env::boxed_clone`] copies the whole simulator (`mj_copyData`).
//!
//! Observations are handed out as f32 through the [`Env`] trait; the f64 values Gymnasium
//! returns are kept and readable with [`MujocoEnv::observation_f64`].

mod ant;
mod half_cheetah;
mod hopper;
mod humanoid;
mod inverted_double_pendulum;
mod inverted_pendulum;
mod parameters;
mod reacher;
mod render;
mod swimmer;
mod walker2d;

pub use ant::{ANT_ENTRY, AntTask};
pub use half_cheetah::{HALF_CHEETAH_ENTRY, HalfCheetahTask};
pub use hopper::{HOPPER_ENTRY, HopperTask};
pub use humanoid::{HUMANOID_ENTRY, HumanoidTask};
pub use inverted_double_pendulum::{INVERTED_DOUBLE_PENDULUM_ENTRY, InvertedDoublePendulumTask};
pub use inverted_pendulum::{INVERTED_PENDULUM_ENTRY, InvertedPendulumTask};
pub use parameters::PhysicsScales;
pub use reacher::{REACHER_ENTRY, ReacherTask};
pub use render::View;
pub use swimmer::{SWIMMER_ENTRY, SwimmerTask};
pub use walker2d::{WALKER2D_ENTRY, Walker2dTask};

/// `InvertedPendulum-v5`.
pub type InvertedPendulum = MujocoEnv<InvertedPendulumTask>;
/// `InvertedDoublePendulum-v5`.
pub type InvertedDoublePendulum = MujocoEnv<InvertedDoublePendulumTask>;
/// `Reacher-v5`.
pub type Reacher = MujocoEnv<ReacherTask>;
/// `Swimmer-v5`.
pub type Swimmer = MujocoEnv<SwimmerTask>;
/// `HalfCheetah-v5`.
pub type HalfCheetah = MujocoEnv<HalfCheetahTask>;
/// `Hopper-v5`.
pub type Hopper = MujocoEnv<HopperTask>;
/// `Walker2d-v5`.
pub type Walker2d = MujocoEnv<Walker2dTask>;
/// `Ant-v5`.
pub type Ant = MujocoEnv<AntTask>;
/// `Humanoid-v5`.
pub type Humanoid = MujocoEnv<HumanoidTask>;

use std::io::Write;
use std::sync::{Arc, Mutex};

use deeprl_core::env::check_state;
use deeprl_core::render::RgbFrame;
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, BoxSpace, CoreError, Env, EnvSpec, Result, Space, StepOutcome};
pub use mujoco_rs::prelude::{MjData, MjModel};
use rand::RngExt;

use crate::classic::{check_obs_len, default_rng, invalid_action, maybe_reseed, needs_reset};
use crate::options::{EnvOption, EnvOptions};

/// The simulator data of a task, sharing its compiled model.
pub type SimData = MjData<Arc<MjModel>>;

/// One MuJoCo task: its model, its v5 keyword arguments and Gymnasium's observation,
/// reward and termination code for it.
///
/// [`MujocoEnv`] runs the simulator; the task only reads it.
pub trait MujocoTask: Clone + Send + 'static {
    /// Registered id, e.g. `HalfCheetah-v5`.
    const ID: &'static str;
    /// File name of the model in Gymnasium's assets, e.g. `half_cheetah.xml`.
    const XML_NAME: &'static str;
    /// The model XML.
    const XML: &'static str;
    /// Time limit Gymnasium registers.
    const MAX_EPISODE_STEPS: usize;
    /// Reward threshold Gymnasium registers, if any.
    const REWARD_THRESHOLD: Option<f64>;
    /// How [`Env::render`] looks at the model.
    const VIEW: View;
    /// Whether the task reads the contact forces `cfrc_ext`, which only
    /// `mj_rnePostConstraint` computes. Gymnasium calls it after every step; it writes
    /// nothing but `cacc`, `cfrc_int` and `cfrc_ext`, which no later step reads, so the
    /// tasks that do not read them skip it (same observations and rewards, less work).
    const READS_CONTACT_FORCES: bool = false;

    /// Simulator steps per environment step.
    fn frame_skip(&self) -> usize;

    /// Checks the options against the model, naming what is wrong, and looks up what the
    /// task reads by name (bodies, sites).
    fn prepare(&mut self, _model: &MjModel) -> Result<()> {
        Ok(())
    }

    /// Length of the observation for `model`.
    fn observation_dim(&self, model: &MjModel) -> usize;

    /// Draws the reset state: `qpos`/`qvel` hold the model's initial state on entry.
    fn reset_state(&self, rng: &mut DeepRng, qpos: &mut [f64], qvel: &mut [f64]);

    /// Writes the observation of the current simulator state.
    fn write_observation(&self, data: &SimData, obs: &mut [f64]);

    /// The position whose change over a step is the forward velocity (x, y), read before
    /// and after the simulator steps; tasks without one return zeros.
    fn tracked_position(&self, _data: &SimData) -> [f64; 2] {
        [0.0, 0.0]
    }

    /// Reward and `terminated` of the step that moved `tracked_position` from `before`
    /// to `after` in `dt` seconds, given the applied action.
    fn reward(&self, data: &SimData, before: [f64; 2], after: [f64; 2], dt: f64, action: &[f32]) -> (f64, bool);
}

/// A MuJoCo task as an [`Env`] (see the [module docs](self)).
#[derive(Clone)]
pub struct MujocoEnv<T: MujocoTask> {
    task: T,
    data: SimData,
    init_qpos: Vec<f64>,
    init_qvel: Vec<f64>,
    reset_qpos: Vec<f64>,
    reset_qvel: Vec<f64>,
    obs: Vec<f64>,
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    rng: DeepRng,
    dt: f64,
    ready: bool,
    /// The shared compiled model of the vendored XML.
    nominal: Arc<MjModel>,
    /// The physical parameters set ([`Env::set_parameter`]) and those the simulated model has:
    /// a new model is made at the next reset or step after they differ.
    scales: PhysicsScales,
    applied: PhysicsScales,
}

impl<T: MujocoTask> std::fmt::Debug for MujocoEnv<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MujocoEnv").field("id", &T::ID).field("qpos", &self.data.qpos()).finish_non_exhaustive()
    }
}

/// Compiled models, one per vendored XML: compiling builds the textures of the XML's
/// materials, which costs far more than making data for it.
static MODELS: Mutex<Vec<(&'static str, Arc<MjModel>)>> = Mutex::new(Vec::new());

/// Warnings that our own vendored models raise and that say nothing to a user:
/// `half_cheetah.xml` is Gymnasium's file byte for byte, and its `settotalmass` still
/// takes effect in MuJoCo 3.17 (the golden replays match), so the notice is only noise.
const EXPECTED_WARNINGS: &[&str] = &["compiler attribute 'settotalmass' is deprecated"];

/// Whether a MuJoCo warning is worth printing.
fn is_worth_printing(warning: &str) -> bool {
    !EXPECTED_WARNINGS.iter().any(|expected| warning.starts_with(expected))
}

/// Prints a MuJoCo warning to stderr, instead of MuJoCo's default of stdout plus a
/// `MUJOCO_LOG.TXT` file in the working directory.
unsafe extern "C" fn warn_on_stderr(message: *const std::ffi::c_char) {
    if message.is_null() {
        return;
    }
    // SAFETY: MuJoCo passes a NUL-terminated message that lives for the whole call.
    let text = unsafe { std::ffi::CStr::from_ptr(message) }.to_string_lossy();
    if !is_worth_printing(&text) {
        return;
    }
    // A failed write to stderr has nowhere better to go; it must not unwind into C.
    let _ = writeln!(std::io::stderr(), "MuJoCo warning: {text}");
}

static WARNING_HANDLER: std::sync::Once = std::sync::Once::new();

fn shared_model(name: &'static str, xml: &'static str) -> Result<Arc<MjModel>> {
    WARNING_HANDLER.call_once(|| {
        // SAFETY: this runs once, before this crate loads its first model; every use of
        // MuJoCo in deeprl goes through this module, so no other thread is inside MuJoCo.
        unsafe { mujoco_rs::mujoco_c::mju_user_warning = Some(warn_on_stderr) };
    });
    let mut models = MODELS.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    if let Some((_, model)) = models.iter().find(|(n, _)| *n == name) {
        return Ok(Arc::clone(model));
    }
    let model = Arc::new(MjModel::from_xml_string(xml).map_err(|e| CoreError::Parse {
        path: format!("assets/mujoco/{name}"),
        reason: format!("MuJoCo could not load the model: {e}"),
    })?);
    models.push((name, Arc::clone(&model)));
    Ok(model)
}

impl<T: MujocoTask> MujocoEnv<T> {
    /// The task with these options, on its vendored model.
    ///
    /// Errors if an option is out of its domain (e.g. `frame_skip = 0`).
    pub fn new(mut task: T) -> Result<Self> {
        let model = shared_model(T::XML_NAME, T::XML)?;
        if task.frame_skip() == 0 {
            return Err(CoreError::InvalidArgument(format!("{}: frame_skip must be at least 1", T::ID)));
        }
        task.prepare(&model)?;
        let dim = task.observation_dim(&model);
        let (low, high): (Vec<f32>, Vec<f32>) =
            model.actuator_ctrlrange().iter().map(|r| (r[0] as f32, r[1] as f32)).unzip();
        let dt = model.opt().timestep * task.frame_skip() as f64;
        let data = MjData::new(Arc::clone(&model));
        let nominal = model;
        let init_qpos = data.qpos().to_vec();
        let init_qvel = data.qvel().to_vec();
        let spec = EnvSpec {
            id: T::ID.to_string(),
            max_episode_steps: Some(T::MAX_EPISODE_STEPS),
            reward_threshold: T::REWARD_THRESHOLD,
        };
        let mut env = Self {
            task,
            data,
            reset_qpos: init_qpos.clone(),
            reset_qvel: init_qvel.clone(),
            init_qpos,
            init_qvel,
            obs: vec![0.0; dim],
            spec,
            observation_space: Space::Box(BoxSpace::uniform(f32::NEG_INFINITY, f32::INFINITY, &[dim])),
            action_space: Space::Box(BoxSpace::new(low, high)),
            rng: default_rng(),
            dt,
            ready: false,
            nominal,
            scales: PhysicsScales::default(),
            applied: PhysicsScales::default(),
        };
        env.data.forward();
        env.task.write_observation(&env.data, &mut env.obs);
        Ok(env)
    }

    /// The task and its options.
    pub fn task(&self) -> &T {
        &self.task
    }

    /// The compiled model.
    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    /// The simulator data (positions, velocities, ...). `cacc`, `cfrc_int` and
    /// `cfrc_ext` are those of the last step only for tasks that read them
    /// ([`MujocoTask::READS_CONTACT_FORCES`]).
    pub fn data(&self) -> &SimData {
        &self.data
    }

    /// Seconds of simulated time per environment step (`timestep * frame_skip`).
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// The current observation in f64, exactly as Gymnasium returns it; the f32
    /// observations of [`Env`] are these values rounded.
    pub fn observation_f64(&self) -> &[f64] {
        &self.obs
    }

    /// Puts the simulator into `(qpos, qvel)` as Gymnasium's `reset` does: fresh data
    /// (`mj_resetData`, which also clears controls and the solver's warm start, so the
    /// future depends on the state alone), the state, then `mj_forward`.
    fn load_state(&mut self, qpos_qvel: Option<&[f64]>) {
        self.data.reset();
        let (qpos, qvel) = match qpos_qvel {
            Some(state) => state.split_at(self.init_qpos.len()),
            None => (&self.reset_qpos[..], &self.reset_qvel[..]),
        };
        self.data.qpos_mut().copy_from_slice(qpos);
        self.data.qvel_mut().copy_from_slice(qvel);
        self.data.forward();
        self.task.write_observation(&self.data, &mut self.obs);
        self.ready = true;
    }

    /// Writes the whole `mjData` array block and the scalars that go with it: positions,
    /// velocities, activations, controls, the solver's warm start and the quantities the last
    /// step derived (body positions, contact forces, ...) that observations and rewards read
    /// before the next step recomputes them. A fresh data of the same model continues bit for
    /// bit from it.
    fn save_data(&self, out: &mut SnapshotWriter) {
        let d = self.data.ffi();
        // As little-endian words, the last one zero-padded.
        let words: Vec<u64> = data_bytes(d)
            .chunks(8)
            .map(|c| {
                let mut w = [0u8; 8];
                w[..c.len()].copy_from_slice(c);
                u64::from_le_bytes(w)
            })
            .collect();
        out.usize(data_bytes(d).len());
        out.u64s(&words);
        out.f64(d.time);
        out.f64s(&d.energy);
        let counts = [d.ntree_awake, d.nbody_awake, d.nparent_awake, d.nv_awake];
        out.u64s(&counts.map(|c| c as u64));
        out.bools(&[d.flg_energypos, d.flg_energyvel, d.flg_subtreevel, d.flg_rnepost]);
    }

    /// Restores what [`save_data`](Self::save_data) wrote.
    fn load_data(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        let len = input.usize()?;
        input.check_len(len, data_bytes(self.data.ffi()).len(), "MuJoCo data bytes")?;
        let words = input.u64s()?;
        input.check_len(words.len(), len.div_ceil(8), "MuJoCo data words")?;
        let bytes: Vec<u8> = words.iter().flat_map(|w| w.to_le_bytes()).take(len).collect();
        let time = input.f64()?;
        let energy = input.f64s()?;
        input.check_len(energy.len(), 2, "MuJoCo energy terms")?;
        let counts = input.u64s()?;
        input.check_len(counts.len(), 4, "MuJoCo awake counts")?;
        let flags = input.bools()?;
        input.check_len(flags.len(), 4, "MuJoCo lazy-evaluation flags")?;
        let count = |i: usize| {
            i32::try_from(counts[i]).map_err(|_| CoreError::InvalidArgument(format!("{}: corrupt awake count", T::ID)))
        };
        // SAFETY: the data is ours and not borrowed elsewhere; `buffer` holds `nbuffer` bytes for
        // this model (the length was checked above), and the scalars are plain values.
        unsafe {
            let d = self.data.ffi_mut();
            std::ptr::copy_nonoverlapping(bytes.as_ptr(), d.buffer.cast::<u8>(), bytes.len());
            d.time = time;
            d.energy.copy_from_slice(&energy);
            (d.ntree_awake, d.nbody_awake, d.nparent_awake, d.nv_awake) = (count(0)?, count(1)?, count(2)?, count(3)?);
            (d.flg_energypos, d.flg_energyvel, d.flg_subtreevel, d.flg_rnepost) =
                (flags[0], flags[1], flags[2], flags[3]);
        }
        Ok(())
    }

    /// Simulates with the model of the scales set, if they changed since the last reset or step.
    fn apply_scales(&mut self) -> Result<()> {
        if self.scales != self.applied {
            let model = self.scales.model(&self.nominal);
            self.data.try_swap_model(model).map_err(|e| {
                CoreError::InvalidArgument(format!(
                    "{}: the scaled model does not fit the simulator's data: {e}",
                    T::ID
                ))
            })?;
            self.applied = self.scales;
        }
        Ok(())
    }

    fn write_f32(&self, obs: &mut [f32]) {
        for (o, v) in obs.iter_mut().zip(&self.obs) {
            *o = *v as f32;
        }
    }

    /// The step of `do_simulation`: controls, `frame_skip` calls of `mj_step`, then
    /// `mj_rnePostConstraint` where the task reads the contact forces `cfrc_ext`.
    fn simulate(&mut self, action: &[f32]) -> StepOutcome {
        let before = self.task.tracked_position(&self.data);
        for (c, a) in self.data.ctrl_mut().iter_mut().zip(action) {
            *c = f64::from(*a);
        }
        for _ in 0..self.task.frame_skip() {
            self.data.step();
        }
        if T::READS_CONTACT_FORCES {
            self.data.rne_post_constraint();
        }
        let after = self.task.tracked_position(&self.data);
        self.task.write_observation(&self.data, &mut self.obs);
        let (reward, terminated) = self.task.reward(&self.data, before, after, self.dt, action);
        StepOutcome { reward, terminated, truncated: false }
    }
}

impl<T: MujocoTask> Env for MujocoEnv<T> {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        check_obs_len(T::ID, obs, self.obs.len())?;
        maybe_reseed(&mut self.rng, seed);
        self.apply_scales()?;
        self.reset_qpos.copy_from_slice(&self.init_qpos);
        self.reset_qvel.copy_from_slice(&self.init_qvel);
        self.task.reset_state(&mut self.rng, &mut self.reset_qpos, &mut self.reset_qvel);
        self.load_state(None);
        self.write_f32(obs);
        Ok(())
    }

    #[inline]
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let values = match action {
            Action::Continuous(v) if v.len() == self.data.ctrl().len() && v.iter().all(|x| x.is_finite()) => v,
            _ => return Err(invalid_action(T::ID, &self.action_space, action)),
        };
        if !self.ready {
            return Err(needs_reset(T::ID));
        }
        check_obs_len(T::ID, obs, self.obs.len())?;
        self.apply_scales()?;
        let outcome = self.simulate(values);
        self.write_f32(obs);
        Ok(outcome)
    }

    fn render(&self) -> Option<RgbFrame> {
        Some(render::draw(&self.data, T::VIEW))
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(self.data.qpos().iter().chain(self.data.qvel()).copied().collect())
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        check_state(T::ID, state, self.init_qpos.len() + self.init_qvel.len())?;
        check_obs_len(T::ID, obs, self.obs.len())?;
        self.apply_scales()?;
        self.load_state(Some(state));
        self.write_f32(obs);
        Ok(())
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section(T::ID);
        self.save_data(out);
        out.f64s(&self.obs);
        out.f64s(&self.reset_qpos);
        out.f64s(&self.reset_qvel);
        out.bool(self.ready);
        out.rng(&self.rng);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section(T::ID)?;
        self.load_data(input)?;
        input.f64s_into(&mut self.obs, "observation")?;
        input.f64s_into(&mut self.reset_qpos, "reset positions")?;
        input.f64s_into(&mut self.reset_qvel, "reset velocities")?;
        self.ready = input.bool()?;
        self.rng = input.rng()?;
        Ok(())
    }

    fn parameters(&self) -> Vec<(&'static str, f64)> {
        self.scales.parameters()
    }

    /// Takes effect at the next reset or step; snapshots leave it to the caller (the domain
    /// randomisation wrapper saves and sets its draws again).
    fn set_parameter(&mut self, name: &str, value: f64) -> Result<()> {
        deeprl_core::env::check_parameter(T::ID, &self.parameters(), name, value)?;
        self.scales.set(name, value)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
}

/// `mjData`'s array block (`nbuffer` bytes: the numeric arrays, no pointers).
fn data_bytes(d: &mujoco_rs::mujoco_c::mjData) -> &[u8] {
    let bytes = usize::try_from(d.nbuffer).unwrap_or(0);
    if d.buffer.is_null() || bytes == 0 {
        return &[];
    }
    // SAFETY: `buffer` is MuJoCo's live allocation of `nbuffer` bytes for this data, and the
    // returned slice borrows `d`, so it cannot outlive the data.
    unsafe { std::slice::from_raw_parts(d.buffer.cast::<u8>(), bytes) }
}

/// A draw from `U[low, high)`, as NumPy's `uniform`.
fn uniform(rng: &mut DeepRng, low: f64, high: f64) -> f64 {
    low + (high - low) * rng.random::<f64>()
}

/// A standard normal draw (Box-Muller), as NumPy's `standard_normal`.
fn standard_normal(rng: &mut DeepRng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Adds `U[-scale, scale)` noise to every value, as `init + uniform(-scale, scale, n)`.
fn add_uniform_noise(rng: &mut DeepRng, values: &mut [f64], scale: f64) {
    for v in values {
        *v += uniform(rng, -scale, scale);
    }
}

/// Adds `scale * N(0, 1)` noise to every value, as `init + scale * standard_normal(n)`.
fn add_normal_noise(rng: &mut DeepRng, values: &mut [f64], scale: f64) {
    for v in values {
        *v += scale * standard_normal(rng);
    }
}

/// `np.sum` of `n` values (`value(i)` is the i-th) in NumPy's order, so that sums match
/// Gymnasium's to the last bit: a plain loop below 8 values, eight interleaved partial sums
/// up to 128, halves (at a multiple of 8) above.
fn numpy_sum<T>(n: usize, value: &impl Fn(usize) -> T) -> T
where
    T: Copy + Default + std::ops::Add<Output = T> + std::ops::AddAssign,
{
    numpy_sum_range(0, n, value)
}

fn numpy_sum_range<T>(start: usize, n: usize, value: &impl Fn(usize) -> T) -> T
where
    T: Copy + Default + std::ops::Add<Output = T> + std::ops::AddAssign,
{
    if n < 8 {
        let mut sum = T::default();
        for i in start..start + n {
            sum += value(i);
        }
        return sum;
    }
    if n > 128 {
        let half = n / 2;
        let half = half - half % 8;
        return numpy_sum_range(start, half, value) + numpy_sum_range(start + half, n - half, value);
    }
    let mut partial = [T::default(); 8];
    for (j, p) in partial.iter_mut().enumerate() {
        *p = value(start + j);
    }
    let blocked = n - n % 8;
    for block in (8..blocked).step_by(8) {
        for (j, p) in partial.iter_mut().enumerate() {
            *p += value(start + block + j);
        }
    }
    let [r0, r1, r2, r3, r4, r5, r6, r7] = partial;
    let mut sum = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7));
    for i in blocked..n {
        sum += value(start + i);
    }
    sum
}

/// `sum(action²)` of a float32 action, in f32 as NumPy computes it.
fn sum_of_squares_f32(action: &[f32]) -> f32 {
    numpy_sum(action.len(), &|i| action[i] * action[i])
}

/// `weight * sum(action²)` as Gymnasium computes it on float32 actions: NumPy keeps the
/// product in float32 (a Python float does not widen a float32 scalar).
fn control_cost(weight: f64, action: &[f32]) -> f64 {
    f64::from(weight as f32 * sum_of_squares_f32(action))
}

/// Whether `lo < x < hi`.
fn strictly_inside(x: f64, (lo, hi): (f64, f64)) -> bool {
    lo < x && x < hi
}

/// Reads a `(low, high)` option written `low:high` (commas separate options), e.g.
/// `healthy_z_range=0.7:inf`.
fn range_or(options: &EnvOptions, key: &str, default: (f64, f64)) -> Result<(f64, f64)> {
    let Some(text) = options.get(key) else { return Ok(default) };
    let bad = || {
        CoreError::InvalidArgument(format!(
            "environment option {key}={text}: expected low:high, e.g. {}:{}",
            default.0, default.1
        ))
    };
    let (lo, hi) = text.split_once(':').ok_or_else(bad)?;
    let parse = |s: &str| s.trim().parse::<f64>().ok().filter(|v| !v.is_nan());
    match (parse(lo), parse(hi)) {
        (Some(lo), Some(hi)) if lo <= hi => Ok((lo, hi)),
        _ => Err(bad()),
    }
}

/// The `frame_skip` option every task takes.
const fn frame_skip_option(default: &'static str) -> EnvOption {
    EnvOption::new("frame_skip", default, "simulator steps per environment step")
}

/// The `reset_noise_scale` option.
const fn reset_noise_option(default: &'static str) -> EnvOption {
    EnvOption::new("reset_noise_scale", default, "scale of the noise added to the initial qpos and qvel")
}

/// The `exclude_current_positions_from_observation` option.
const EXCLUDE_POSITIONS_OPTION: EnvOption = EnvOption::new(
    "exclude_current_positions_from_observation",
    "true",
    "leave the torso's x (and y) position out of the observation",
);

/// Builds a task's environment and applies the time limit (the registry's builders).
fn finish<T: MujocoTask>(task: T, time_limit: bool) -> Result<Box<dyn Env>> {
    Ok(crate::options::finish(MujocoEnv::new(task)?, time_limit))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `qacc` of the upright pole at rest with cart control `u` minus that with none: `M⁻¹ f`
    /// alone (gravity, damping and Coriolis terms cancel).
    fn control_acceleration(env: &mut InvertedPendulum, u: f64) -> Vec<f64> {
        let mut obs = vec![0.0f32; 4];
        let mut qacc = |ctrl: f64| {
            env.set_state(&[0.0; 4], &mut obs).unwrap();
            env.data.ctrl_mut()[0] = ctrl;
            env.data.forward();
            env.data.qacc().to_vec()
        };
        let (with, without) = (qacc(u), qacc(0.0));
        with.iter().zip(&without).map(|(a, b)| a - b).collect()
    }

    #[test]
    fn physical_scales_scale_masses_frictions_and_forces_and_1_is_the_shared_model() {
        let mut env = InvertedPendulum::new(InvertedPendulumTask::default()).unwrap();
        let total = env.model().body_subtreemass()[0];
        let friction = env.model().geom_friction()[0][0];
        let nominal = control_acceleration(&mut env, 0.5);
        assert!(nominal[0].abs() > 1.0, "the control moves the cart: {nominal:?}");
        // Twice the mass (inertia included): the same force, half the acceleration.
        env.set_parameter("mass_scale", 2.0).unwrap();
        let heavy = control_acceleration(&mut env, 0.5);
        assert!((env.model().body_subtreemass()[0] - 2.0 * total).abs() < 1e-12, "mj_setConst's subtree mass");
        for (h, n) in heavy.iter().zip(&nominal) {
            assert!((h - n / 2.0).abs() < 1e-9 * n.abs().max(1.0), "mass x2: {heavy:?} against {nominal:?}");
        }
        // Twice the gear on the nominal mass: twice the acceleration.
        env.set_parameter("mass_scale", 1.0).unwrap();
        env.set_parameter("gain_scale", 2.0).unwrap();
        env.set_parameter("friction_scale", 0.5).unwrap();
        let strong = control_acceleration(&mut env, 0.5);
        for (s, n) in strong.iter().zip(&nominal) {
            assert!((s - 2.0 * n).abs() < 1e-9 * n.abs().max(1.0), "gain x2: {strong:?} against {nominal:?}");
        }
        assert_eq!(env.model().geom_friction()[0][0], 0.5 * friction);
        let names: Vec<&str> = env.parameters().iter().map(|(n, _)| *n).collect();
        assert_eq!(names, ["mass_scale", "friction_scale", "gain_scale"]);
        assert_eq!(env.parameters()[2].1, 2.0);
        // Back to 1: the shared model again, and the same episode as a fresh env's.
        env.set_parameter("gain_scale", 1.0).unwrap();
        env.set_parameter("friction_scale", 1.0).unwrap();
        let mut fresh = InvertedPendulum::new(InvertedPendulumTask::default()).unwrap();
        let (mut a, mut b) = (vec![0.0f32; 4], vec![0.0f32; 4]);
        env.reset_into(Some(3), &mut a).unwrap();
        fresh.reset_into(Some(3), &mut b).unwrap();
        assert!(std::ptr::eq(env.model(), fresh.model()), "nominal scales simulate the shared model");
        for t in 0..20 {
            let action = Action::Continuous(vec![(t as f32 * 0.7).sin()]);
            env.step_into(&action, &mut a).unwrap();
            fresh.step_into(&action, &mut b).unwrap();
            assert_eq!(a, b, "step {t}");
        }
        let err = env.set_parameter("mass", 2.0).unwrap_err().to_string();
        assert!(err.contains("mass_scale, friction_scale, gain_scale"), "{err}");
        let err = env.set_parameter("gain_scale", 0.0).unwrap_err().to_string();
        assert!(err.contains("finite and positive"), "{err}");
    }

    #[test]
    fn range_options_parse_low_colon_high() {
        let o = EnvOptions::from_pairs(&[("r", "0.7:inf"), ("bad", "1"), ("rev", "2:1")]).unwrap();
        assert_eq!(range_or(&o, "r", (0.0, 1.0)).unwrap(), (0.7, f64::INFINITY));
        assert_eq!(range_or(&o, "absent", (0.0, 1.0)).unwrap(), (0.0, 1.0));
        assert!(range_or(&o, "bad", (0.0, 1.0)).unwrap_err().to_string().contains("bad=1"));
        assert!(range_or(&o, "rev", (0.0, 1.0)).is_err());
    }

    #[test]
    fn numpy_sum_order_hand_values() {
        // Eight partial sums: ((1+2)+(3+4))+((5+6)+(7+8)) + 9 = 45.
        assert_eq!(numpy_sum(9, &|i| (i + 1) as f64), 45.0);
        // Next to 1e16 (ulp 2) a sequential loop loses every one added to it (sum 1); NumPy's
        // partial sums lose only the first: ((1e16+1)+(1+1)) + ((1+1)+(1+1)) - 1e16 + 1 = 7.
        let v = [1e16, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, -1e16, 1.0];
        assert_eq!(v.iter().sum::<f64>(), 1.0);
        assert_eq!(numpy_sum(v.len(), &|i| v[i]), 7.0);
        assert_eq!(numpy_sum(200, &|_| 1.0f32), 200.0);
    }

    #[test]
    fn only_the_vendored_models_known_warnings_are_hidden() {
        let settotalmass = "compiler attribute 'settotalmass' is deprecated and will be removed in a future \
                            release: scale the masses and densities in the model";
        assert!(!is_worth_printing(settotalmass));
        assert!(is_worth_printing("Nan, Inf or huge value in QACC at DOF 0. The simulation is unstable."));
        assert!(is_worth_printing("compiler attribute 'other' is deprecated"));
    }

    #[test]
    fn control_cost_hand_value() {
        // 0.1 * (0.5² + (-1)² + 0²) = 0.125
        assert!((control_cost(0.1, &[0.5, -1.0, 0.0]) - 0.125).abs() < 1e-12);
    }
}
