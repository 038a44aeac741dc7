//! Replay-buffer throughput at 1M transitions of 17-dim observations (6-dim actions):
//! add (single and vector-env batches), uniform / n-step / prioritized sampling, priority
//! updates, and memory against the raw bytes. Prints a table; run with
//! `cargo bench -p deeprl-core --bench buffers`.

use std::hint::black_box;
use std::time::Instant;

use deeprl_core::Result;
use deeprl_core::buffers::{
    Batch, NStepConfig, NStepReplayBuffer, PrioritizedConfig, PrioritizedReplayBuffer, ReplayBuffer, Transition,
    TransitionBatch,
};
use deeprl_core::seeding::rng_from_seed;
use rand::RngExt;

const CAPACITY: usize = 1_000_000;
const OBS_DIM: usize = 17;
const ACTION_DIM: usize = 6;
const NUM_ENVS: usize = 16;
const BATCH_SIZE: usize = 256;
const SAMPLE_CALLS: usize = 20_000;

struct Row {
    what: &'static str,
    items: usize,
    seconds: f64,
}

impl Row {
    fn print(&self) {
        let rate = self.items as f64 / self.seconds;
        println!("{:<44} {:>12} {:>10.3} {:>16.0} {:>10.1}", self.what, self.items, self.seconds, rate, 1e9 / rate);
    }
}

fn timed(what: &'static str, items: usize, f: impl FnOnce() -> Result<()>) -> Result<Row> {
    let start = Instant::now();
    f()?;
    Ok(Row { what, items, seconds: start.elapsed().as_secs_f64() })
}

fn main() -> Result<()> {
    let mut rng = rng_from_seed(0);
    // A pool of distinct transitions to copy from, so adds are not all one cache line.
    let pool = 4096;
    let obs: Vec<f32> = (0..pool * OBS_DIM).map(|_| rng.random::<f32>()).collect();
    let actions: Vec<f32> = (0..pool * ACTION_DIM).map(|_| rng.random::<f32>()).collect();
    let rewards: Vec<f32> = (0..pool).map(|_| rng.random::<f32>()).collect();
    let terminated: Vec<bool> = (0..pool).map(|_| rng.random::<f32>() < 0.01).collect();
    let truncated: Vec<bool> = (0..pool).map(|_| rng.random::<f32>() < 0.005).collect();
    let transition = |i: usize| {
        let i = i % (pool - 1);
        Transition {
            obs: &obs[i * OBS_DIM..(i + 1) * OBS_DIM],
            action: &actions[i * ACTION_DIM..(i + 1) * ACTION_DIM],
            reward: rewards[i],
            next_obs: &obs[(i + 1) * OBS_DIM..(i + 2) * OBS_DIM],
            terminated: terminated[i],
            truncated: truncated[i],
        }
    };
    let env_batch = |step: usize| {
        let first = (step * NUM_ENVS) % (pool - NUM_ENVS - 1);
        let rows = first..first + NUM_ENVS;
        TransitionBatch {
            obs: &obs[rows.start * OBS_DIM..rows.end * OBS_DIM],
            actions: &actions[rows.start * ACTION_DIM..rows.end * ACTION_DIM],
            rewards: &rewards[rows.clone()],
            next_obs: &obs[(rows.start + 1) * OBS_DIM..(rows.end + 1) * OBS_DIM],
            terminated: &terminated[rows.clone()],
            truncated: &truncated[rows],
        }
    };

    let mut table = Vec::new();
    let mut buffer = ReplayBuffer::new(CAPACITY, OBS_DIM, ACTION_DIM)?;
    table.push(timed("ReplayBuffer::add (fill 1M)", CAPACITY, || {
        for i in 0..CAPACITY {
            buffer.add(&transition(i))?;
        }
        Ok(())
    })?);
    let steps = CAPACITY / NUM_ENVS;
    table.push(timed("ReplayBuffer::add_batch (16 envs, wrap 1M)", steps * NUM_ENVS, || {
        for s in 0..steps {
            buffer.add_batch(&env_batch(s))?;
        }
        Ok(())
    })?);
    let mut batch = Batch::new();
    table.push(timed("ReplayBuffer::sample_into (256) transitions", SAMPLE_CALLS * BATCH_SIZE, || {
        for _ in 0..SAMPLE_CALLS {
            buffer.sample_into(BATCH_SIZE, &mut rng, &mut batch)?;
            black_box(&batch);
        }
        Ok(())
    })?);

    let n_step = NStepConfig { n: 3, gamma: 0.99, num_envs: NUM_ENVS };
    let mut nstep = NStepReplayBuffer::new(CAPACITY, OBS_DIM, ACTION_DIM, n_step)?;
    table.push(timed("NStepReplayBuffer::add_batch (n=3, 16 envs)", steps * NUM_ENVS, || {
        for s in 0..steps {
            nstep.add_batch(&env_batch(s))?;
        }
        Ok(())
    })?);
    table.push(timed("NStepReplayBuffer::sample_into (256)", SAMPLE_CALLS * BATCH_SIZE, || {
        for _ in 0..SAMPLE_CALLS {
            nstep.sample_into(BATCH_SIZE, &mut rng, &mut batch)?;
            black_box(&batch);
        }
        Ok(())
    })?);

    let mut prioritized = PrioritizedReplayBuffer::new(CAPACITY, OBS_DIM, ACTION_DIM, PrioritizedConfig::default())?;
    table.push(timed("PrioritizedReplayBuffer::add (fill 1M)", CAPACITY, || {
        for i in 0..CAPACITY {
            prioritized.add(0, &transition(i))?;
        }
        Ok(())
    })?);
    let td_errors: Vec<f32> = (0..BATCH_SIZE).map(|_| rng.random_range(0.0..2.0)).collect();
    let mut indices = vec![0; BATCH_SIZE];
    table.push(timed("Prioritized sample_into (256)", SAMPLE_CALLS * BATCH_SIZE, || {
        for _ in 0..SAMPLE_CALLS {
            prioritized.sample_into(BATCH_SIZE, &mut rng, &mut batch)?;
            black_box(&batch);
        }
        indices.copy_from_slice(&batch.indices);
        Ok(())
    })?);
    table.push(timed("Prioritized update_priorities (256)", SAMPLE_CALLS * BATCH_SIZE, || {
        for _ in 0..SAMPLE_CALLS {
            prioritized.update_priorities(&indices, &td_errors)?;
        }
        Ok(())
    })?);

    println!("replay buffers: capacity {CAPACITY}, obs_dim {OBS_DIM}, action_dim {ACTION_DIM}, batch {BATCH_SIZE}");
    println!("{:<44} {:>12} {:>10} {:>16} {:>10}", "operation", "transitions", "seconds", "transitions/s", "ns each");
    table.iter().for_each(Row::print);

    let raw = ReplayBuffer::raw_bytes(CAPACITY, OBS_DIM, ACTION_DIM);
    println!();
    println!("{:<44} {:>14} {:>8}", "memory", "bytes", "x raw");
    let memory = [
        ("raw (obs + next_obs + action + reward + 2 flags)", raw),
        ("ReplayBuffer", buffer.memory_bytes()),
        ("NStepReplayBuffer storage", nstep.storage().memory_bytes()),
        ("PrioritizedReplayBuffer storage", prioritized.storage().memory_bytes()),
    ];
    for (what, bytes) in memory {
        println!("{what:<44} {bytes:>14} {:>8.3}", bytes as f64 / raw as f64);
    }
    Ok(())
}
