//! Q-networks for discrete actions: `Q(s, ·)` for every action in one forward pass, shared by
//! DQN and fitted Q-iteration.
//!
//! Two back ends behind one interface:
//! - vector observations: a hand-written MLP ([`deeprl_nn::fast::FastMlp`]) with no autograd
//!   graph, which is where DQN spends its time;
//! - image observations `[C, H, W]`: a candle [`CnnEncoder`] followed by a linear head, trained
//!   through candle's autograd.
//!
//! Training goes through the gradient of the loss with respect to the network's output
//! (`∂L/∂Q [batch × actions]`, computed by the algorithm): [`QNetwork::train_step`]
//! back-propagates it, clips the global gradient norm and takes one Adam step. With the dueling
//! head (Wang et al., 2016) the network outputs `V(s)` and `A(s, a)` and combines them as
//! `Q(s, a) = V(s) + A(s, a) − mean_a' A(s, a')`.

use std::collections::BTreeMap;

use deeprl_core::seeding::DeepRng;
use deeprl_nn::candle_core::{DType, Device, Tensor};
use deeprl_nn::error::CandleContext;
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::optim::Optimizer;
use deeprl_nn::{Activation, AdamConfig, CnnConfig, CnnEncoder, Init, Linear, MlpConfig, NnError, ParamStore, Result};
use serde::{Deserialize, Serialize};

use crate::nets::critic::FrozenLayers;

/// Which network reads the observation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EncoderKind {
    /// An MLP for flat observations, a CNN for `[C, H, W]` ones (Nature CNN from 36×36 up,
    /// the small-grid CNN below).
    #[default]
    Auto,
    /// An MLP over the flattened observation.
    Mlp,
    /// The Nature-DQN convolutional encoder (`[C, H, W]` observations, pixels in 0..=255).
    NatureCnn,
    /// The small convolutional encoder for MinAtar-sized grids.
    SmallGridCnn,
}

/// The shape of a Q-network.
#[derive(Clone, Debug, PartialEq)]
pub struct QNetSpec {
    /// Observation shape (`[d]` flat, `[C, H, W]` images).
    pub obs_shape: Vec<usize>,
    /// Number of discrete actions.
    pub n_actions: usize,
    /// Hidden widths of the MLP (unused by the CNN encoders, which end in their own dense layer).
    pub hidden: Vec<usize>,
    /// Hidden activation of the MLP.
    pub activation: Activation,
    /// Dueling head: `Q = V + A − mean A`.
    pub dueling: bool,
    /// Which encoder reads the observation.
    pub encoder: EncoderKind,
}

impl QNetSpec {
    /// Values in one flat observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_shape.iter().product()
    }

    /// The encoder actually used (resolving [`EncoderKind::Auto`]).
    pub fn resolved_encoder(&self) -> EncoderKind {
        match (self.encoder, self.obs_shape.as_slice()) {
            (EncoderKind::Auto, [_, h, w]) if *h >= 36 && *w >= 36 => EncoderKind::NatureCnn,
            (EncoderKind::Auto, [_, _, _]) => EncoderKind::SmallGridCnn,
            (EncoderKind::Auto, _) => EncoderKind::Mlp,
            (kind, _) => kind,
        }
    }

    fn check(&self) -> Result<()> {
        if self.n_actions == 0 || self.obs_dim() == 0 {
            return Err(NnError::InvalidArgument(format!(
                "Q-network: observation shape {:?} and {} actions must all be non-zero",
                self.obs_shape, self.n_actions
            )));
        }
        match self.resolved_encoder() {
            EncoderKind::Mlp if self.dueling && self.hidden.is_empty() => Err(NnError::InvalidArgument(
                "Q-network: the dueling head needs at least one hidden layer to share".into(),
            )),
            EncoderKind::NatureCnn | EncoderKind::SmallGridCnn if self.obs_shape.len() != 3 => {
                Err(NnError::InvalidArgument(format!(
                    "Q-network: a CNN encoder needs [C, H, W] observations, got shape {:?}",
                    self.obs_shape
                )))
            }
            _ => Ok(()),
        }
    }
}

/// `Q = V + A − mean A` row by row: `va [batch × (1 + actions)]` holds `V` then the advantages.
fn dueling_combine(va: &[f32], n_actions: usize, q: &mut [f32]) {
    for (row, out) in va.chunks_exact(n_actions + 1).zip(q.chunks_exact_mut(n_actions)) {
        let (v, adv) = (row[0], &row[1..]);
        let mean = adv.iter().sum::<f32>() / n_actions as f32;
        for (o, a) in out.iter_mut().zip(adv) {
            *o = v + (a - mean);
        }
    }
}

/// The gradient through [`dueling_combine`]: `∂L/∂V = Σ_a g_a`, `∂L/∂A_a = g_a − mean_a g`.
fn dueling_backward(grad_q: &[f32], n_actions: usize, grad_va: &mut [f32]) {
    for (g, out) in grad_q.chunks_exact(n_actions).zip(grad_va.chunks_exact_mut(n_actions + 1)) {
        let sum: f32 = g.iter().sum();
        let mean = sum / n_actions as f32;
        out[0] = sum;
        for (o, gi) in out[1..].iter_mut().zip(g) {
            *o = gi - mean;
        }
    }
}

/// `Σ g²` over 64 f32 partial sums (which vectorise on any x86-64), combined in f64: several
/// times faster than accumulating 10⁵ gradient values in f64, and relatively accurate to about
/// 1e-6, plenty for gradient clipping.
fn sum_of_squares(values: &[f32]) -> f64 {
    const LANES: usize = 64;
    let mut acc = [0.0f32; LANES];
    let chunks = values.chunks_exact(LANES);
    let tail: f64 = chunks.remainder().iter().map(|&g| f64::from(g * g)).sum();
    for chunk in chunks {
        for (a, &g) in acc.iter_mut().zip(chunk) {
            *a += g * g;
        }
    }
    acc.iter().map(|&a| f64::from(a)).sum::<f64>() + tail
}

/// One thread's buffers for forward and backward passes over some rows of a batch.
#[derive(Debug)]
struct Lane {
    infer: (Workspace, Option<Workspace>),
    train: (Workspace, Option<Workspace>),
    grads_body: Vec<f32>,
    grads_head: Vec<f32>,
    grad_va: Vec<f32>,
    grad_features: Vec<f32>,
}

impl Lane {
    fn new(body: &FastMlp, head: Option<&FastMlp>, max_batch: usize, n: usize) -> Result<Self> {
        let workspaces = |b: usize| -> Result<(Workspace, Option<Workspace>)> {
            Ok((body.workspace(b)?, head.map(|h| h.workspace(b)).transpose()?))
        };
        let features = head.map_or(0, FastMlp::input_dim);
        Ok(Self {
            infer: workspaces(max_batch)?,
            train: workspaces(max_batch)?,
            grads_body: body.zero_grads(),
            grads_head: head.map_or_else(Vec::new, FastMlp::zero_grads),
            grad_va: vec![0.0; if head.is_some() { max_batch * (n + 1) } else { 0 }],
            grad_features: vec![0.0; max_batch * features],
        })
    }

    /// `q = Q(obs, ·)` for `rows` rows, through the training or the inference buffers.
    fn forward(&mut self, nets: Nets<'_>, obs: &[f32], rows: usize, train: bool, q: &mut [f32]) -> Result<()> {
        let ws = if train { &mut self.train } else { &mut self.infer };
        let out = nets.body.forward_ws(obs, rows, &mut ws.0)?;
        match (nets.head, ws.1.as_mut()) {
            (Some(head), Some(head_ws)) => dueling_combine(head.forward_ws(out, rows, head_ws)?, nets.n, q),
            _ => q.copy_from_slice(out),
        }
        Ok(())
    }

    /// This lane's gradients (overwritten) from `grad_q` over its last training forward pass.
    fn backward(&mut self, nets: Nets<'_>, grad_q: &[f32]) -> Result<()> {
        let rows = self.train.0.batch();
        match (nets.head, self.train.1.as_mut()) {
            (Some(head), Some(head_ws)) => {
                let grad_va = &mut self.grad_va[..rows * (nets.n + 1)];
                dueling_backward(grad_q, nets.n, grad_va);
                let grad_features = &mut self.grad_features[..rows * head.input_dim()];
                head.backward(head_ws, grad_va, &mut self.grads_head, Some(grad_features))?;
                nets.body.backward(&mut self.train.0, grad_features, &mut self.grads_body, None)
            }
            _ => nets.body.backward(&mut self.train.0, grad_q, &mut self.grads_body, None),
        }
    }
}

/// The networks a [`Lane`] runs, shared read-only between the two threads of a split step.
#[derive(Clone, Copy)]
struct Nets<'a> {
    body: &'a FastMlp,
    head: Option<&'a FastMlp>,
    n: usize,
}

/// Fewest rows a batch needs to be split between two threads (16 per thread: below that the
/// hand-off costs more than the second core saves).
const SPLIT_MIN_ROWS: usize = 32;

/// The MLP back end: `body` is the whole network (plain) or the shared trunk (dueling, then
/// `head` maps its features to `[V, A…]`).
///
/// With two threads (`--threads 2`) a batch of at least [`SPLIT_MIN_ROWS`] rows is split in
/// two halves, each run forward and backward on its own core ([`fast::parallel::join`]) into
/// its own partial gradient; the halves are summed, clipped and stepped on both cores too.
/// That is one hand-off per pass instead of one per matrix product. Results then differ from
/// one thread's in the last bits (the sum over rows is taken in two parts), but are the same
/// for every run with two threads.
#[derive(Debug)]
struct FastQ {
    body: FastMlp,
    head: Option<FastMlp>,
    n_actions: usize,
    max_batch: usize,
    lane: Lane,
    /// The second thread's buffers, made on the first split pass.
    second: Option<Box<Lane>>,
    q_infer: Vec<f32>,
    q_train: Vec<f32>,
    /// Rows of the last training forward pass, and how many of them went to the first lane
    /// (all of them unless it was split).
    train_rows: (usize, usize),
    adam: Option<(fast::Adam, fast::Adam)>,
    /// Layers whose gradients are zeroed before each step (`frozen_layers`).
    frozen: Option<FrozenLayers>,
}

impl FastQ {
    fn new(spec: &QNetSpec, max_batch: usize, rng: &mut DeepRng) -> Result<Self> {
        let obs_dim = spec.obs_dim();
        let n = spec.n_actions;
        let (body, head) = if spec.dueling {
            let (features, trunk) = spec.hidden.split_last().map_or((obs_dim, &[][..]), |(l, t)| (*l, t));
            let body = FastMlp::new(
                &MlpConfig::new(obs_dim, trunk, features)
                    .activation(spec.activation)
                    .output_activation(spec.activation)
                    .torch_default_init(),
                rng,
            )?;
            let head = FastMlp::new(&MlpConfig::new(features, &[], n + 1).torch_default_init(), rng)?;
            (body, Some(head))
        } else {
            let config = MlpConfig::new(obs_dim, &spec.hidden, n).activation(spec.activation).torch_default_init();
            (FastMlp::new(&config, rng)?, None)
        };
        Ok(Self {
            lane: Lane::new(&body, head.as_ref(), max_batch, n)?,
            second: None,
            q_infer: vec![0.0; max_batch * n],
            q_train: vec![0.0; max_batch * n],
            train_rows: (0, 0),
            n_actions: n,
            max_batch,
            body,
            head,
            adam: None,
            frozen: None,
        })
    }

    /// Rows of a `batch`-row pass that the first thread takes: half when it is split.
    fn split_rows(batch: usize) -> usize {
        if batch >= SPLIT_MIN_ROWS && fast::parallel::two_threads() { batch.div_ceil(2) } else { batch }
    }

    fn forward(&mut self, obs: &[f32], batch: usize, train: bool) -> Result<&[f32]> {
        let n = self.n_actions;
        let first = Self::split_rows(batch);
        let q = if train { &mut self.q_train } else { &mut self.q_infer };
        let q = &mut q[..batch * n];
        let nets = Nets { body: &self.body, head: self.head.as_ref(), n };
        if first == batch {
            self.lane.forward(nets, obs, batch, train, q)?;
        } else {
            if self.second.is_none() {
                self.second = Some(Box::new(Lane::new(&self.body, self.head.as_ref(), self.max_batch, n)?));
            }
            let second = self
                .second
                .as_deref_mut()
                .ok_or_else(|| NnError::InvalidArgument("Q-network: no second lane".into()))?;
            let (q0, q1) = q.split_at_mut(first * n);
            let (obs0, obs1) = obs.split_at(first * (obs.len() / batch));
            let lane = &mut self.lane;
            let (r0, r1) = fast::parallel::join(
                || lane.forward(nets, obs0, first, train, q0),
                || second.forward(nets, obs1, batch - first, train, q1),
            );
            r0?;
            r1?;
        }
        if train {
            self.train_rows = (batch, first);
        }
        Ok(&q[..])
    }

    fn backward(&mut self, grad_q: &[f32]) -> Result<()> {
        let nets = Nets { body: &self.body, head: self.head.as_ref(), n: self.n_actions };
        let (batch, first) = self.train_rows;
        match self.second.as_deref_mut() {
            Some(second) if first < batch => {
                let (g0, g1) = grad_q.split_at(first * self.n_actions);
                let lane = &mut self.lane;
                let (r0, r1) = fast::parallel::join(|| lane.backward(nets, g0), || second.backward(nets, g1));
                r0?;
                r1
            }
            _ => self.lane.backward(nets, grad_q),
        }
    }

    fn clip_and_step(&mut self, max_grad_norm: Option<f64>) -> Result<f64> {
        let (batch, first) = self.train_rows;
        let lane = &mut self.lane;
        let mut norm = match self.second.as_deref() {
            // The two halves' partial gradients, summed (and squared) on both cores.
            Some(second) if first < batch => (fast::add_and_sum_of_squares(&mut lane.grads_body, &second.grads_body)?
                + fast::add_and_sum_of_squares(&mut lane.grads_head, &second.grads_head)?)
            .sqrt(),
            _ => (sum_of_squares(&lane.grads_body) + sum_of_squares(&lane.grads_head)).sqrt(),
        };
        if let Some(frozen) = &self.frozen {
            // Frozen layers take no step (Adam's moments stay 0) and do not count in the norm.
            frozen.zero(0, &mut lane.grads_body);
            frozen.zero(1, &mut lane.grads_head);
            norm = (sum_of_squares(&lane.grads_body) + sum_of_squares(&lane.grads_head)).sqrt();
        }
        // §7.6: rescale the whole gradient to norm `max` when it is longer.
        let scale = match max_grad_norm {
            Some(max) if norm.is_finite() && norm > max => (max / norm) as f32,
            _ => 1.0,
        };
        let Some((adam_body, adam_head)) = &mut self.adam else {
            return Err(NnError::InvalidArgument("Q-network: train_step on a network without an optimiser".into()));
        };
        adam_body.step_scaled(self.body.params_mut(), &lane.grads_body, scale)?;
        if let Some(head) = &mut self.head {
            adam_head.step_scaled(head.params_mut(), &lane.grads_head, scale)?;
        }
        Ok(norm)
    }

    fn nets_mut(&mut self) -> impl Iterator<Item = &mut FastMlp> {
        std::iter::once(&mut self.body).chain(self.head.as_mut())
    }

    fn nets(&self) -> impl Iterator<Item = &FastMlp> {
        std::iter::once(&self.body).chain(self.head.as_ref())
    }

    fn part_names(&self) -> &'static [&'static str] {
        if self.head.is_some() { &["body", "head"] } else { &["mlp"] }
    }
}

/// The CNN back end (candle autograd).
struct CandleQ {
    store: ParamStore,
    encoder: CnnEncoder,
    head: Linear,
    dueling: bool,
    obs_shape: [usize; 3],
    q_infer: Vec<f32>,
    q_train: Vec<f32>,
    train_out: Option<Tensor>,
    grads: Option<deeprl_nn::candle_core::backprop::GradStore>,
    adam: Option<deeprl_nn::Adam>,
}

impl CandleQ {
    fn new(spec: &QNetSpec, rng: &mut DeepRng) -> Result<Self> {
        let [c, h, w] = spec.obs_shape[..] else {
            return Err(NnError::InvalidArgument(format!(
                "CNN Q-network: shape {:?} is not [C, H, W]",
                spec.obs_shape
            )));
        };
        let config = match spec.resolved_encoder() {
            EncoderKind::NatureCnn => CnnConfig::nature(c, h, w),
            _ => CnnConfig::small_grid(c, h, w),
        };
        let mut store = ParamStore::cpu();
        let encoder = config.build(&mut store, "cnn", rng)?;
        let outputs = spec.n_actions + usize::from(spec.dueling);
        let head = Linear::new(&mut store, "head", encoder.output_dim(), outputs, Init::TorchDefault, rng)?;
        Ok(Self {
            store,
            encoder,
            head,
            dueling: spec.dueling,
            obs_shape: [c, h, w],
            q_infer: Vec::new(),
            q_train: Vec::new(),
            train_out: None,
            grads: None,
            adam: None,
        })
    }

    fn output(&self, obs: &[f32], batch: usize, n: usize) -> Result<Tensor> {
        let [c, h, w] = self.obs_shape;
        let x = Tensor::from_slice(obs, (batch, c, h, w), &Device::Cpu).ctx(|| "CNN Q-network input".into())?;
        let out = self.head.forward(&self.encoder.forward(&x)?)?;
        if !self.dueling {
            return Ok(out);
        }
        // Q = V + A − mean A (Wang et al., 2016, eq. 9).
        let v = out.narrow(1, 0, 1).ctx(|| "dueling V".into())?;
        let a = out.narrow(1, 1, n).ctx(|| "dueling A".into())?;
        let mean = a.mean_keepdim(1).ctx(|| "dueling mean A".into())?;
        a.broadcast_sub(&mean).and_then(|d| d.broadcast_add(&v)).ctx(|| "dueling combine".into())
    }

    fn forward(&mut self, obs: &[f32], batch: usize, train: bool, n: usize) -> Result<&[f32]> {
        let out = self.output(obs, batch, n)?;
        let values: Vec<f32> = out.flatten_all().and_then(|t| t.to_vec1()).ctx(|| "CNN Q-values".into())?;
        if train {
            self.train_out = Some(out);
            self.q_train = values;
            Ok(&self.q_train)
        } else {
            self.q_infer = values;
            Ok(&self.q_infer)
        }
    }

    fn backward(&mut self, grad_q: &[f32], batch: usize, n: usize) -> Result<()> {
        let out = self
            .train_out
            .as_ref()
            .ok_or_else(|| NnError::InvalidArgument("Q-network: backward before a training forward pass".into()))?;
        let g = Tensor::from_slice(grad_q, (batch, n), &Device::Cpu).ctx(|| "CNN gradient of Q".into())?;
        // L' = Σ Q ⊙ g has the same parameter gradient as L when g = ∂L/∂Q.
        let surrogate = (out * g).and_then(|t| t.sum_all()).ctx(|| "CNN surrogate loss".into())?;
        self.grads = Some(surrogate.backward().ctx(|| "CNN backward".into())?);
        Ok(())
    }

    fn clip_and_step(&mut self, max_grad_norm: Option<f64>) -> Result<f64> {
        let grads = self
            .grads
            .as_mut()
            .ok_or_else(|| NnError::InvalidArgument("Q-network: optimiser step before backward".into()))?;
        let norm = match max_grad_norm {
            Some(max) => deeprl_nn::clip_grad_norm(grads, &self.store, max)?,
            None => deeprl_nn::grad_norm(grads, &self.store)?,
        };
        let adam = self.adam.as_mut().ok_or_else(|| {
            NnError::InvalidArgument("Q-network: train_step on a network without an optimiser".into())
        })?;
        adam.step(grads)?;
        self.grads = None;
        Ok(norm)
    }
}

impl std::fmt::Debug for CandleQ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CandleQ").field("obs_shape", &self.obs_shape).field("dueling", &self.dueling).finish()
    }
}

#[derive(Debug)]
enum Backend {
    Fast(Box<FastQ>),
    Candle(Box<CandleQ>),
}

/// A Q-network `s ↦ Q(s, ·)` with its own forward buffers and, once
/// [`enable_training`](Self::enable_training) is called, its own Adam optimiser. A target
/// network is a second `QNetwork` of the same spec kept in step with
/// [`copy_from`](Self::copy_from) or [`polyak_from`](Self::polyak_from).
#[derive(Debug)]
pub struct QNetwork {
    spec: QNetSpec,
    max_batch: usize,
    backend: Backend,
}

impl QNetwork {
    /// A network of shape `spec` for batches of up to `max_batch` rows, initialised from `rng`
    /// (torch's default init, as SB3's DQN).
    pub fn new(spec: &QNetSpec, max_batch: usize, rng: &mut DeepRng) -> Result<Self> {
        spec.check()?;
        if max_batch == 0 {
            return Err(NnError::InvalidArgument("Q-network: max_batch must be at least 1".into()));
        }
        let backend = match spec.resolved_encoder() {
            EncoderKind::Mlp | EncoderKind::Auto => Backend::Fast(Box::new(FastQ::new(spec, max_batch, rng)?)),
            EncoderKind::NatureCnn | EncoderKind::SmallGridCnn => Backend::Candle(Box::new(CandleQ::new(spec, rng)?)),
        };
        Ok(Self { spec: spec.clone(), max_batch, backend })
    }

    /// The shape.
    pub fn spec(&self) -> &QNetSpec {
        &self.spec
    }

    /// The largest batch a forward pass takes.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// Number of actions (columns of the output).
    pub fn n_actions(&self) -> usize {
        self.spec.n_actions
    }

    /// Number of scalar parameters.
    pub fn num_params(&self) -> usize {
        match &self.backend {
            Backend::Fast(f) => f.nets().map(FastMlp::num_params).sum(),
            Backend::Candle(c) => c.store.num_scalars(),
        }
    }

    /// Leaves the layers `names` as they are during training (`["mlp.0"]`, `["body", "head.0"]`:
    /// the checkpoint's part names, a whole part without the index), for fine-tuning a
    /// transferred network. An unknown name is an error listing the layers; the CNN back end
    /// has no frozen layers.
    pub fn freeze(&mut self, names: &[String]) -> crate::harness::Result<()> {
        if names.is_empty() {
            return Ok(());
        }
        match &mut self.backend {
            Backend::Fast(f) => {
                let parts: Vec<(&str, &FastMlp)> = f.part_names().iter().copied().zip(f.nets()).collect();
                f.frozen = Some(FrozenLayers::new(names, &parts)?);
                Ok(())
            }
            Backend::Candle(_) => Err(crate::harness::HarnessError::Config(
                "frozen_layers: the CNN Q-network has none to freeze (the MLP one has)".into(),
            )),
        }
    }

    /// Gives the network an Adam optimiser (needed by [`train_step`](Self::train_step)).
    pub fn enable_training(&mut self, config: AdamConfig) -> Result<()> {
        match &mut self.backend {
            Backend::Fast(f) => {
                let head_params = f.head.as_ref().map_or(0, FastMlp::num_params);
                f.adam = Some((fast::Adam::new(f.body.num_params(), config)?, fast::Adam::new(head_params, config)?));
            }
            Backend::Candle(c) => {
                c.adam = Some(deeprl_nn::Adam::new(&c.store, config)?);
            }
        }
        Ok(())
    }

    /// Sets the optimiser's learning rate (for a schedule); a no-op without an optimiser.
    pub fn set_learning_rate(&mut self, lr: f64) {
        match &mut self.backend {
            Backend::Fast(f) => {
                if let Some((a, b)) = &mut f.adam {
                    a.set_learning_rate(lr);
                    b.set_learning_rate(lr);
                }
            }
            Backend::Candle(c) => {
                if let Some(adam) = &mut c.adam {
                    adam.set_learning_rate(lr);
                }
            }
        }
    }

    fn check_input(&self, obs: &[f32], batch: usize) -> Result<()> {
        if batch == 0 || batch > self.max_batch {
            return Err(NnError::InvalidArgument(format!(
                "Q-network: batch {batch} outside 1..={} (the network's max_batch)",
                self.max_batch
            )));
        }
        if obs.len() != batch * self.spec.obs_dim() {
            return Err(NnError::Shape(format!(
                "Q-network: {} observation values for a batch of {batch} observations of {} values",
                obs.len(),
                self.spec.obs_dim()
            )));
        }
        Ok(())
    }

    /// `Q(s, ·)` for a row-major batch of observations: `[batch × n_actions]`. Does not touch
    /// the buffers of a pending training step.
    pub fn q_values(&mut self, obs: &[f32], batch: usize) -> Result<&[f32]> {
        self.check_input(obs, batch)?;
        let n = self.spec.n_actions;
        match &mut self.backend {
            Backend::Fast(f) => f.forward(obs, batch, false),
            Backend::Candle(c) => c.forward(obs, batch, false, n),
        }
    }

    /// The forward pass of a training step: `Q(s, ·)` like [`q_values`](Self::q_values), keeping
    /// what [`train_step`](Self::train_step) needs.
    pub fn forward_train(&mut self, obs: &[f32], batch: usize) -> Result<&[f32]> {
        self.check_input(obs, batch)?;
        let n = self.spec.n_actions;
        match &mut self.backend {
            Backend::Fast(f) => f.forward(obs, batch, true),
            Backend::Candle(c) => c.forward(obs, batch, true, n),
        }
    }

    /// Back-propagates `grad_q = ∂L/∂Q [batch × n_actions]` through the last
    /// [`forward_train`](Self::forward_train), scales the gradient to a global L2 norm of at
    /// most `max_grad_norm` (notes §7.6) and takes one Adam step. Returns the norm before clipping.
    pub fn train_step(&mut self, grad_q: &[f32], max_grad_norm: Option<f64>) -> Result<f64> {
        let n = self.spec.n_actions;
        if grad_q.is_empty() || !grad_q.len().is_multiple_of(n) || grad_q.len() / n > self.max_batch {
            return Err(NnError::Shape(format!(
                "Q-network: gradient of {} values is not a batch of rows of {n} actions",
                grad_q.len()
            )));
        }
        let batch = grad_q.len() / n;
        match &mut self.backend {
            Backend::Fast(f) => {
                if f.train_rows.0 != batch {
                    return Err(NnError::Shape(format!(
                        "Q-network: gradient for {batch} rows, the training forward pass had {}",
                        f.train_rows.0
                    )));
                }
                f.backward(grad_q)?;
                f.clip_and_step(max_grad_norm)
            }
            Backend::Candle(c) => {
                c.backward(grad_q, batch, n)?;
                c.clip_and_step(max_grad_norm)
            }
        }
    }

    /// Copies every parameter of `source` (a hard target-network update, notes §7.2).
    pub fn copy_from(&mut self, source: &QNetwork) -> Result<()> {
        self.polyak_from(source, 1.0)
    }

    /// Polyak averaging `θ ← (1 − τ)·θ + τ·θ_source` (notes §7.2 with τ_notes = 1 − τ);
    /// τ = 1 copies.
    pub fn polyak_from(&mut self, source: &QNetwork, tau: f64) -> Result<()> {
        match (&mut self.backend, &source.backend) {
            (Backend::Fast(t), Backend::Fast(s)) => {
                if t.head.is_some() != s.head.is_some() {
                    return Err(NnError::ParamMismatch("Q-network: dueling and plain heads differ".into()));
                }
                for (tn, sn) in t.nets_mut().zip(s.nets()) {
                    if tau == 1.0 {
                        fast::hard_update(tn, sn)?;
                    } else {
                        fast::polyak_update(tn, sn, tau)?;
                    }
                }
                Ok(())
            }
            (Backend::Candle(t), Backend::Candle(s)) => {
                if tau == 1.0 {
                    deeprl_nn::hard_update(&t.store, &s.store)
                } else {
                    deeprl_nn::polyak_update(&t.store, &s.store, tau)
                }
            }
            _ => Err(NnError::ParamMismatch("Q-network: MLP and CNN networks cannot be mixed".into())),
        }
    }

    /// Every parameter in one flat vector (body, then the dueling head), as a distributed
    /// learner publishes them; the MLP back end only.
    pub fn flat_params(&self, out: &mut Vec<f32>) -> Result<()> {
        out.clear();
        match &self.backend {
            Backend::Fast(f) => {
                f.nets().for_each(|net| out.extend_from_slice(net.params()));
                Ok(())
            }
            Backend::Candle(_) => {
                Err(NnError::InvalidArgument("Q-network: flat parameters exist for the MLP encoder only".into()))
            }
        }
    }

    /// Sets every parameter from [`flat_params`](Self::flat_params)' layout.
    pub fn set_flat_params(&mut self, values: &[f32]) -> Result<()> {
        let expected = self.num_params();
        if values.len() != expected {
            return Err(NnError::Shape(format!(
                "Q-network: {} flat parameters, the network has {expected}",
                values.len()
            )));
        }
        match &mut self.backend {
            Backend::Fast(f) => {
                let mut rest = values;
                for net in f.nets_mut() {
                    let (mine, tail) = rest.split_at(net.num_params());
                    net.set_params(mine)?;
                    rest = tail;
                }
                Ok(())
            }
            Backend::Candle(_) => {
                Err(NnError::InvalidArgument("Q-network: flat parameters exist for the MLP encoder only".into()))
            }
        }
    }

    /// The weights as named tensors under `prefix` (`{prefix}.mlp.{i}.weight`, or
    /// `{prefix}.body.*`/`{prefix}.head.*` with the dueling head, or the CNN's parameter names),
    /// plus the Adam moments (`{prefix}.adam.*`) when `with_optimizer` and the MLP back end.
    pub fn tensors(&self, prefix: &str, with_optimizer: bool) -> Result<Vec<(String, Tensor)>> {
        let mut out = Vec::new();
        match &self.backend {
            Backend::Fast(f) => {
                for (net, part) in f.nets().zip(f.part_names()) {
                    out.extend(net.to_tensors(&format!("{prefix}.{part}"))?);
                }
                if with_optimizer && let Some((a, b)) = &f.adam {
                    for (adam, part) in [a, b].into_iter().zip(f.part_names()) {
                        let (m, v) = adam.moments();
                        if m.is_empty() {
                            continue;
                        }
                        let steps = [adam.steps() as f32];
                        for (name, values) in [("m", m), ("v", v), ("steps", &steps[..])] {
                            let t = Tensor::from_slice(values, values.len(), &Device::Cpu)
                                .ctx(|| "Adam state tensor".into())?;
                            out.push((format!("{prefix}.adam.{part}.{name}"), t));
                        }
                    }
                }
            }
            Backend::Candle(c) => {
                for (name, t) in c.store.tensors() {
                    out.push((format!("{prefix}.{name}"), t));
                }
            }
        }
        Ok(out)
    }

    /// Loads what [`tensors`](Self::tensors) wrote under `prefix` (Adam moments too, if present
    /// and the network trains). Shapes must match.
    pub fn load_tensors(&mut self, prefix: &str, tensors: &BTreeMap<String, Tensor>) -> Result<()> {
        match &mut self.backend {
            Backend::Fast(f) => {
                let parts = f.part_names();
                for (net, part) in f.nets_mut().zip(parts) {
                    net.load_tensors(&format!("{prefix}.{part}"), tensors)?;
                }
                if let Some((a, b)) = &mut f.adam {
                    for (adam, part) in [a, b].into_iter().zip(parts) {
                        let get = |name: &str| -> Option<Vec<f32>> {
                            tensors.get(&format!("{prefix}.adam.{part}.{name}")).and_then(|t| t.to_vec1().ok())
                        };
                        if let (Some(m), Some(v), Some(steps)) = (get("m"), get("v"), get("steps")) {
                            adam.restore(&m, &v, steps.first().copied().unwrap_or(0.0) as u64)?;
                        }
                    }
                }
                Ok(())
            }
            Backend::Candle(c) => {
                for (name, var) in c.store.iter() {
                    let key = format!("{prefix}.{name}");
                    let t = tensors
                        .get(&key)
                        .ok_or_else(|| NnError::ParamMismatch(format!("Q-network: no tensor {key:?}")))?;
                    if t.dims() != var.dims() {
                        return Err(NnError::ParamMismatch(format!(
                            "Q-network: tensor {key:?} has shape {:?}, expected {:?}",
                            t.dims(),
                            var.dims()
                        )));
                    }
                    var.set(&t.to_dtype(DType::F32).ctx(|| format!("converting {key:?}"))?)
                        .ctx(|| format!("loading {key:?}"))?;
                }
                Ok(())
            }
        }
    }
}

/// Flush-to-zero / denormals-are-zero guard (now part of [`deeprl_nn::fast`], which holds it in
/// every forward, backward and Adam step); re-exported for callers that used it from here.
pub use deeprl_nn::fast::FlushSubnormals;

pub use crate::nets::q_loss::argmax;

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::rng_from_seed;

    fn spec(dueling: bool) -> QNetSpec {
        QNetSpec {
            obs_shape: vec![3],
            n_actions: 2,
            hidden: vec![8, 8],
            activation: Activation::Relu,
            dueling,
            encoder: EncoderKind::Auto,
        }
    }

    #[test]
    fn dueling_combination_and_gradient_match_hand_values() {
        // V = 1, A = (2, 4): mean A = 3, Q = (0, 2).
        let mut q = [0.0; 2];
        dueling_combine(&[1.0, 2.0, 4.0], 2, &mut q);
        assert_eq!(q, [0.0, 2.0]);
        // g = (1, 3): dV = 4, dA = (1 − 2, 3 − 2) = (−1, 1).
        let mut g = [0.0; 3];
        dueling_backward(&[1.0, 3.0], 2, &mut g);
        assert_eq!(g, [4.0, -1.0, 1.0]);
    }

    /// One small step against ∂L/∂Q must lower L = Q(s0, 0) + Q(s1, 1), with and without the
    /// dueling head (the gradient flows through the head and the trunk the right way).
    #[test]
    fn first_adam_step_moves_parameters_against_the_gradient_sign() {
        for dueling in [false, true] {
            let mut net = QNetwork::new(&spec(dueling), 4, &mut rng_from_seed(3)).unwrap();
            net.enable_training(AdamConfig { lr: 1e-3, ..AdamConfig::default() }).unwrap();
            let obs = [0.5f32, -1.0, 2.0, 1.0, 0.3, -0.7];
            let before: Vec<f32> = net.q_values(&obs, 2).unwrap().to_vec();
            net.forward_train(&obs, 2).unwrap();
            // Minimise Q(s0, 0) + Q(s1, 1): after one step both must fall.
            net.train_step(&[1.0, 0.0, 0.0, 1.0], None).unwrap();
            let after: Vec<f32> = net.q_values(&obs, 2).unwrap().to_vec();
            assert!(after[0] < before[0] && after[3] < before[3], "dueling {dueling}: {before:?} -> {after:?}");
        }
    }

    #[test]
    fn polyak_and_hard_updates_mix_parameters() {
        let mut rng = rng_from_seed(5);
        let source = QNetwork::new(&spec(false), 2, &mut rng).unwrap();
        let mut target = QNetwork::new(&spec(false), 2, &mut rng).unwrap();
        let s = source.tensors("q", false).unwrap();
        let t0 = target.tensors("q", false).unwrap();
        target.polyak_from(&source, 0.25).unwrap();
        let t1 = target.tensors("q", false).unwrap();
        for ((a, b), c) in s.iter().zip(&t0).zip(&t1) {
            let (a, b, c): (Vec<f32>, Vec<f32>, Vec<f32>) = (
                a.1.flatten_all().unwrap().to_vec1().unwrap(),
                b.1.flatten_all().unwrap().to_vec1().unwrap(),
                c.1.flatten_all().unwrap().to_vec1().unwrap(),
            );
            for i in 0..a.len() {
                assert!((c[i] - (0.75 * b[i] + 0.25 * a[i])).abs() < 1e-6);
            }
        }
        let mut source = source;
        target.copy_from(&source).unwrap();
        let obs = [0.1f32, 0.2, 0.3];
        let qs = source.q_values(&obs, 1).unwrap().to_vec();
        assert_eq!(target.q_values(&obs, 1).unwrap(), qs.as_slice());
    }
}
