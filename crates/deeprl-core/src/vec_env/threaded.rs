//! [`ThreadedVecEnv`]: environments spread over worker threads.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::mpsc::{Receiver, RecvError, SyncSender, TryRecvError, sync_channel};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::env::{Action, Env, EnvSpec};
use crate::error::{CoreError, Result};
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::space::Space;
use crate::vec_env::{SyncVecEnv, VecBatch, VecEnv};

/// What the main thread asks a worker to do.
#[derive(Clone, Copy, Debug)]
enum Command {
    Reset(Option<u64>),
    Step,
    Shutdown,
}

/// A worker's environments and the actions for its next step, shared with the main
/// thread (which only touches it while the worker is idle).
struct Shared<E> {
    envs: SyncVecEnv<E>,
    actions: Vec<Action>,
}

struct Worker<E> {
    /// Global index of the worker's first environment.
    first: usize,
    count: usize,
    shared: Arc<Mutex<Shared<E>>>,
    commands: SyncSender<Command>,
    results: Receiver<Result<()>>,
    handle: Option<JoinHandle<()>>,
}

impl<E> Worker<E> {
    fn lock(&self) -> Result<MutexGuard<'_, Shared<E>>> {
        self.shared.lock().map_err(|_| CoreError::Worker {
            index: self.first,
            reason: "the worker panicked earlier and its environments are unusable".into(),
        })
    }
}

/// Steps its environments on `num_workers` threads, each owning a contiguous slice of them:
/// the calling thread steps the first slice itself while `num_workers − 1` worker threads
/// step the others (so with one worker nothing runs on another thread).
///
/// Results are bit-identical to [`SyncVecEnv`] with the same environments and seed:
/// seeds depend on the global environment index, not on the worker. An environment
/// error comes back as the same error `SyncVecEnv` would return (naming the
/// environment index); a panicking or vanished worker comes back as
/// [`CoreError::Worker`]. Dropping the vector stops and joins the workers.
pub struct ThreadedVecEnv<E: Env + 'static = Box<dyn Env>> {
    /// The first slice, stepped on the calling thread.
    local: Shared<E>,
    /// Environments in `local`.
    local_count: usize,
    /// The other slices' threads.
    workers: Vec<Worker<E>>,
    num_envs: usize,
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    batch: VecBatch,
    /// Per worker: whether the current command reached it (reused, so steps do not allocate).
    sent: Vec<bool>,
}

/// How long a worker polls for its next command before it blocks.
const SPIN: Duration = Duration::from_micros(100);

/// `rx.recv()`, polling for up to [`SPIN`] first: commands come every 10-200 µs, and a blocked
/// thread's idle (virtual) CPU can take longer than that to wake (measured: HalfCheetah-v5, 8
/// envs on 2 workers, 10-11k env steps/s blocking at once, 40-50k polling first). The calling
/// thread polls the same way for the workers' answers: it has just stepped its own slice, so
/// the wait is short, and each polling thread has a core of its own.
fn recv_soon<T>(rx: &Receiver<T>) -> std::result::Result<T, RecvError> {
    let start = Instant::now();
    loop {
        match rx.try_recv() {
            Ok(value) => return Ok(value),
            Err(TryRecvError::Disconnected) => return Err(RecvError),
            Err(TryRecvError::Empty) if start.elapsed() >= SPIN => return rx.recv(),
            Err(TryRecvError::Empty) => std::hint::spin_loop(),
        }
    }
}

fn panic_message(payload: &(dyn Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic payload".to_string()
    }
}

fn worker_loop<E: Env>(
    first: usize,
    shared: &Mutex<Shared<E>>,
    commands: &Receiver<Command>,
    results: &SyncSender<Result<()>>,
) {
    while let Ok(command) = recv_soon(commands) {
        let run = |f: &mut dyn FnMut(&mut Shared<E>) -> Result<()>| -> Result<()> {
            let mut guard = shared.lock().map_err(|_| CoreError::Worker {
                index: first,
                reason: "the worker panicked earlier and its environments are unusable".into(),
            })?;
            // Caught while the lock is held, so the mutex is not poisoned; the interrupted
            // `SyncVecEnv` is left needing a reset, so later steps fail cleanly.
            catch_unwind(AssertUnwindSafe(|| f(&mut guard))).map_err(|payload| CoreError::Worker {
                index: first,
                reason: format!("an environment panicked: {}", panic_message(payload.as_ref())),
            })?
        };
        let outcome = match command {
            Command::Shutdown => break,
            Command::Reset(seed) => run(&mut |s| s.envs.reset(seed).map(|_| ())),
            Command::Step => run(&mut |s| {
                let Shared { envs, actions } = s;
                envs.step(actions).map(|_| ())
            }),
        };
        if results.send(outcome).is_err() {
            break;
        }
    }
}

/// Overwrites `dst` with `src`, reusing `dst`'s allocation where both hold vectors.
fn assign_action(dst: &mut Action, src: &Action) {
    match (dst, src) {
        (Action::Continuous(d), Action::Continuous(s)) => {
            d.clear();
            d.extend_from_slice(s);
        }
        (Action::MultiDiscrete(d), Action::MultiDiscrete(s)) => {
            d.clear();
            d.extend_from_slice(s);
        }
        (Action::MultiBinary(d), Action::MultiBinary(s)) => {
            d.clear();
            d.extend_from_slice(s);
        }
        (d, s) => *d = s.clone(),
    }
}

impl<E: Env + 'static> ThreadedVecEnv<E> {
    /// Spreads `envs` over `num_workers` threads (at most one per environment); errors if
    /// `envs` is empty, `num_workers` is 0, the spaces differ, or a thread cannot start.
    pub fn new(envs: Vec<E>, num_workers: usize) -> Result<Self> {
        if num_workers == 0 {
            return Err(CoreError::InvalidArgument("a threaded vector env needs at least one worker".into()));
        }
        // Validates emptiness and spaces once, over all environments.
        let all = SyncVecEnv::new(envs)?;
        let spec = all.spec().clone();
        let observation_space = all.observation_space().clone();
        let action_space = all.action_space().clone();
        let mut envs = all.into_envs();
        let num_envs = envs.len();
        let num_workers = num_workers.min(num_envs);

        // Balanced contiguous slices: the first `num_envs % num_workers` get one more.
        let slice = |w: usize| num_envs / num_workers + usize::from(w < num_envs % num_workers);
        let local_count = slice(0);
        let rest = envs.split_off(local_count);
        let local =
            Shared { envs: SyncVecEnv::with_offset(std::mem::replace(&mut envs, rest), 0)?, actions: Vec::new() };
        let mut workers = Vec::with_capacity(num_workers - 1);
        let mut first = local_count;
        for w in 1..num_workers {
            let count = slice(w);
            let rest = envs.split_off(count);
            let chunk = std::mem::replace(&mut envs, rest);
            let shared =
                Arc::new(Mutex::new(Shared { envs: SyncVecEnv::with_offset(chunk, first)?, actions: Vec::new() }));
            let (command_tx, command_rx) = sync_channel::<Command>(1);
            let (result_tx, result_rx) = sync_channel::<Result<()>>(1);
            let thread_shared = Arc::clone(&shared);
            let handle = std::thread::Builder::new()
                .name(format!("deeprl-vec-env-{w}"))
                .spawn(move || worker_loop(first, &thread_shared, &command_rx, &result_tx))
                .map_err(|e| CoreError::Worker { index: first, reason: format!("cannot start worker thread: {e}") })?;
            workers.push(Worker {
                first,
                count,
                shared,
                commands: command_tx,
                results: result_rx,
                handle: Some(handle),
            });
            first += count;
        }
        Ok(Self {
            local,
            local_count,
            batch: VecBatch::new(num_envs, observation_space.flat_dim()),
            sent: vec![false; workers.len()],
            workers,
            num_envs,
            spec,
            observation_space,
            action_space,
        })
    }

    /// `num_envs` environments built by `make(i)`, spread over `num_workers` threads.
    pub fn from_fn(num_envs: usize, num_workers: usize, make: impl FnMut(usize) -> Result<E>) -> Result<Self> {
        super::check_num_envs(num_envs)?;
        Self::new((0..num_envs).map(make).collect::<Result<_>>()?, num_workers)
    }

    /// A sensible worker count: the machine's available parallelism (1 if unknown).
    pub fn default_workers() -> usize {
        std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
    }

    /// Number of threads stepping environments (the calling thread included).
    pub fn num_workers(&self) -> usize {
        self.workers.len() + 1
    }

    /// Runs `command` on the calling thread's slice, as a worker would: a panic comes back as
    /// a [`CoreError::Worker`], leaving the interrupted slice needing a reset.
    fn run_local(&mut self, command: Command) -> Result<()> {
        let Shared { envs, actions } = &mut self.local;
        catch_unwind(AssertUnwindSafe(|| match command {
            Command::Reset(seed) => envs.reset(seed).map(|_| ()),
            Command::Step => envs.step(actions).map(|_| ()),
            Command::Shutdown => Ok(()),
        }))
        .map_err(|payload| CoreError::Worker {
            index: 0,
            reason: format!("an environment panicked: {}", panic_message(payload.as_ref())),
        })?
    }

    /// Sends `command` to every worker, runs it on the calling thread's slice, waits for all
    /// answers, and on success gathers the batches. The first error (in environment order) is
    /// returned, after every worker that received the command has answered, so the protocol
    /// stays in step.
    fn broadcast(&mut self, command: Command) -> Result<()> {
        let mut first_error = None;
        for (worker, sent) in self.workers.iter().zip(self.sent.iter_mut()) {
            *sent = worker.commands.send(command).is_ok();
            if !*sent {
                first_error.get_or_insert(CoreError::Worker {
                    index: worker.first,
                    reason: "the worker thread has exited".into(),
                });
            }
        }
        if let Err(e) = self.run_local(command) {
            // The local slice holds the lowest environment indices.
            first_error = Some(e);
        }
        for (worker, sent) in self.workers.iter().zip(&self.sent) {
            if !*sent {
                continue;
            }
            let answer = recv_soon(&worker.results).unwrap_or_else(|_| {
                Err(CoreError::Worker { index: worker.first, reason: "the worker thread has exited".into() })
            });
            if let Err(e) = answer {
                first_error.get_or_insert(e);
            }
        }
        if let Some(e) = first_error {
            return Err(e);
        }
        self.batch.clear_step();
        self.batch.copy_part(0, self.local.envs.batch());
        for worker in &self.workers {
            let shared = worker.lock()?;
            self.batch.copy_part(worker.first, shared.envs.batch());
        }
        Ok(())
    }
}

impl<E: Env + 'static> VecEnv for ThreadedVecEnv<E> {
    fn num_envs(&self) -> usize {
        self.num_envs
    }

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&VecBatch> {
        let _profile = crate::profile::scope(crate::profile::Phase::Env);
        self.broadcast(Command::Reset(seed))?;
        Ok(&self.batch)
    }

    fn step(&mut self, actions: &[Action]) -> Result<&VecBatch> {
        let _profile = crate::profile::scope(crate::profile::Phase::Env);
        if actions.len() != self.num_envs {
            return Err(CoreError::Shape(format!(
                "{} actions for a vector of {} environments",
                actions.len(),
                self.num_envs
            )));
        }
        // Check every action first so an invalid one steps no environment, as SyncVecEnv.
        let mine = &actions[..self.local_count];
        self.local.envs.check_actions(mine)?;
        if self.local.actions.len() == mine.len() {
            self.local.actions.iter_mut().zip(mine).for_each(|(d, s)| assign_action(d, s));
        } else {
            self.local.actions = mine.to_vec();
        }
        for worker in &self.workers {
            let mut shared = worker.lock()?;
            let mine = &actions[worker.first..worker.first + worker.count];
            shared.envs.check_actions(mine)?;
            if shared.actions.len() == mine.len() {
                shared.actions.iter_mut().zip(mine).for_each(|(d, s)| assign_action(d, s));
            } else {
                shared.actions = mine.to_vec();
            }
        }
        self.broadcast(Command::Step)?;
        Ok(&self.batch)
    }

    fn batch(&self) -> &VecBatch {
        &self.batch
    }

    /// Saves each slice in environment order (workers are idle between commands, so their
    /// environments are read under the lock); the result equals `SyncVecEnv`'s sections.
    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section("ThreadedVecEnv");
        out.usize(self.workers.len() + 1);
        self.local.envs.save_snapshot(out)?;
        for worker in &self.workers {
            worker.lock()?.envs.save_snapshot(out)?;
        }
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("ThreadedVecEnv")?;
        let slices = input.usize()?;
        input.check_len(
            slices,
            self.workers.len() + 1,
            "stepping threads (use the same --threads as the saved run)",
        )?;
        self.local.envs.load_snapshot(input)?;
        for worker in &self.workers {
            worker.lock()?.envs.load_snapshot(input)?;
        }
        self.batch.clear_step();
        self.batch.copy_part(0, self.local.envs.batch());
        for worker in &self.workers {
            let shared = worker.lock()?;
            self.batch.copy_part(worker.first, shared.envs.batch());
        }
        Ok(())
    }
}

impl<E: Env + 'static> Drop for ThreadedVecEnv<E> {
    fn drop(&mut self) {
        for worker in &self.workers {
            // Never blocks: every earlier command has been answered, so the slot is free.
            let _ = worker.commands.try_send(Command::Shutdown);
        }
        for worker in &mut self.workers {
            if let Some(handle) = worker.handle.take() {
                // A worker that panicked outside `catch_unwind` has nothing left to report.
                let _ = handle.join();
            }
        }
    }
}
