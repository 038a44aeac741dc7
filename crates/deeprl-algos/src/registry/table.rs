//! The rows of the algorithm table ([`super::algorithms`]): one per trainable algorithm, in
//! the order `deeprl zoo` lists them.

use super::{AlgoEntry, broker_env_options, dagger_expert, train_with};
use crate::continuous::{
    Ddpg, DdpgConfig, Diayn, DiaynConfig, Mbpo, MbpoConfig, Sac, SacConfig, SkewFit, SkewFitConfig, Td3, Td3Config,
};
use crate::distributed::{A3c, A3cConfig, Apex, ApexConfig, Impala, ImpalaConfig, R2d2, R2d2Config};
use crate::imitation::gail::{Gail, GailConfig};
use crate::imitation::gcl::{Gcl, GclConfig};
use crate::imitation::{Bc, BcConfig, Dagger, DaggerConfig};
use crate::model_based::{
    Gps, GpsConfig, ModelBackprop, ModelBackpropConfig, Pets, PetsConfig, Planet, PlanetConfig, Plato, PlatoConfig,
};
use crate::pg::a2c::{A2c, A2cConfig};
use crate::pg::online_ac::{OnlineAc, OnlineAcConfig};
use crate::pg::ppo::{Ppo, PpoConfig};
use crate::pg::reinforce::{Reinforce, ReinforceConfig};
use crate::pg::trpo::{Trpo, TrpoConfig};
use crate::value::boot_dqn::{BootDqn, BootDqnConfig};
use crate::value::cem_q::{CemQ, CemQConfig};
use crate::value::dqn::{Dqn, DqnConfig};
use crate::value::naf::{Naf, NafConfig};

pub(super) static ALGORITHMS: &[AlgoEntry] = &[
    AlgoEntry {
        name: "reinforce",
        description: "Monte-Carlo policy gradient with reward-to-go, baselines and importance sampling (notes §4)",
        train: |req| train_with::<ReinforceConfig, Reinforce>(req, "reinforce", Reinforce::new, Reinforce::load),
        load: |dir, env| Ok(Box::new(Reinforce::load(dir, env)?)),
    },
    AlgoEntry {
        name: "dqn",
        description: "DQN: replay, target network, double Q, n-step, prioritized replay, dueling (notes §7)",
        train: |req| train_with::<DqnConfig, Dqn>(req, "dqn", Dqn::from_factory, Dqn::load_from_factory),
        load: |dir, env| Ok(Box::new(Dqn::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "boot_dqn",
        description: "Bootstrapped DQN with randomised priors: an ensemble, a member per episode (notes §17.2.5)",
        train: |req| {
            train_with::<BootDqnConfig, BootDqn>(req, "boot_dqn", BootDqn::from_factory, BootDqn::load_from_factory)
        },
        load: |dir, env| Ok(Box::new(BootDqn::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "soft_q",
        description: "Soft Q-learning: soft (log-sum-exp) Bellman backup, Boltzmann policy, replay, target net (notes §13)",
        train: |req| {
            train_with::<crate::value::soft_q::SoftQConfig, crate::value::soft_q::SoftQ>(
                req,
                "soft_q",
                crate::value::soft_q::SoftQ::from_factory,
                crate::value::soft_q::SoftQ::load_from_factory,
            )
        },
        load: |dir, env| Ok(Box::new(crate::value::soft_q::SoftQ::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "naf",
        description: "NAF: Q = V + quadratic advantage, closed-form argmax over continuous actions (notes §7.5)",
        train: |req| train_with::<NafConfig, Naf>(req, "naf", Naf::from_factory, Naf::load_from_factory),
        load: |dir, env| Ok(Box::new(Naf::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "cem_q",
        description: "Continuous-action Q-learning, max over actions by CEM or sampling (QT-Opt style, notes §7.5)",
        train: |req| train_with::<CemQConfig, CemQ>(req, "cem_q", CemQ::from_factory, CemQ::load_from_factory),
        load: |dir, env| Ok(Box::new(CemQ::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "ddpg",
        description: "DDPG: a deterministic actor trained through a learned Q, Polyak targets (notes §7.5)",
        train: |req| train_with::<DdpgConfig, Ddpg>(req, "ddpg", Ddpg::from_factory, Ddpg::load_from_factory),
        load: |dir, env| Ok(Box::new(Ddpg::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "td3",
        description: "TD3: DDPG with clipped double Q, target policy smoothing, delayed actor updates (notes §7.5)",
        train: |req| train_with::<Td3Config, Td3>(req, "td3", Td3::from_factory, Td3::load_from_factory),
        load: |dir, env| Ok(Box::new(Td3::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "sac",
        description: "SAC: max-entropy actor-critic, tanh-Gaussian policy, twin critics, auto temperature (notes §13)",
        train: |req| train_with::<SacConfig, Sac>(req, "sac", Sac::from_factory, Sac::load_from_factory),
        load: |dir, env| Ok(Box::new(Sac::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "diayn",
        description: "DIAYN: skills without reward, SAC on log q(z|s) − log p(z) from a learned skill discriminator (notes §19.3)",
        train: |req| train_with::<DiaynConfig, Diayn>(req, "diayn", Diayn::from_factory, Diayn::load_from_factory),
        load: |dir, env| Ok(Box::new(Diayn::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "skew_fit",
        description: "Skew-Fit: reaching goals without reward, SAC on goals from a VAE refit with weights p(x)^α (notes §19.2)",
        train: |req| {
            train_with::<SkewFitConfig, SkewFit>(req, "skew_fit", SkewFit::from_factory, SkewFit::load_from_factory)
        },
        load: |dir, env| Ok(Box::new(SkewFit::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "pets",
        description: "PETS: MPC with CEM through a learned probabilistic ensemble of dynamics models (notes §10.3)",
        train: |req| train_with::<PetsConfig, Pets>(req, "pets", Pets::from_factory, Pets::load_from_factory),
        load: |dir, env| Ok(Box::new(Pets::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "planet",
        description: "PlaNet: CEM-MPC in the latent space of a recurrent state-space model learned from pixels (notes §10.4)",
        train: |req| train_with::<PlanetConfig, Planet>(req, "planet", Planet::from_factory, Planet::load_from_factory),
        load: |dir, env| Ok(Box::new(Planet::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "model_backprop",
        description: "Model-based RL v2.0: a policy trained by backpropagating the return through a learned model (notes §11.2)",
        train: |req| {
            train_with::<ModelBackpropConfig, ModelBackprop>(
                req,
                "model_backprop",
                ModelBackprop::from_factory,
                ModelBackprop::load_from_factory,
            )
        },
        load: |dir, env| Ok(Box::new(ModelBackprop::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "gps",
        description: "Guided policy search: iLQR on the known dynamics teaches a neural policy, tied by dual descent (notes §11.3)",
        train: |req| train_with::<GpsConfig, Gps>(req, "gps", Gps::from_factory, Gps::load_from_factory),
        load: |dir, env| Ok(Box::new(Gps::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "plato",
        description: "PLATO: DAgger from an iLQR-MPC teacher, acting by an adaptive teacher kept near the learner (notes §11.3.1)",
        train: |req| train_with::<PlatoConfig, Plato>(req, "plato", Plato::from_factory, Plato::load_from_factory),
        load: |dir, env| Ok(Box::new(Plato::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "mbpo",
        description: "MBPO: SAC on short branches rolled out in a learned probabilistic ensemble (Dyna, notes §11.4)",
        train: |req| train_with::<MbpoConfig, Mbpo>(req, "mbpo", Mbpo::from_factory, Mbpo::load_from_factory),
        load: |dir, env| Ok(Box::new(Mbpo::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "ppo",
        description: "PPO: clipped surrogate, GAE, minibatch epochs, optional KL penalty with dual descent (notes §8.6)",
        train: |req| train_with::<PpoConfig, Ppo>(req, "ppo", Ppo::from_factory, Ppo::load_from_factory),
        load: |dir, env| Ok(Box::new(Ppo::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "a2c",
        description: "A2C: synchronous batch actor-critic with n-step or GAE advantages, RMSprop (notes §5)",
        train: |req| train_with::<A2cConfig, A2c>(req, "a2c", A2c::from_factory, A2c::load_from_factory),
        load: |dir, env| Ok(Box::new(A2c::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "impala",
        description: "IMPALA: actors on a stale policy, V-trace off-policy correction; in-process or over Redis (notes §16)",
        train: |req| {
            let attach = |agent: Impala, fresh: bool| match &req.broker {
                Some(broker) => agent.connect_broker(broker, fresh, &broker_env_options(req)?),
                None => Ok(agent),
            };
            train_with::<ImpalaConfig, Impala>(
                req,
                "impala",
                |config, env_fn, seed| attach(Impala::from_factory(config, env_fn, seed)?, true),
                |dir, env_fn| attach(Impala::load_from_factory(dir, env_fn)?, false),
            )
        },
        load: |dir, env| Ok(Box::new(Impala::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "a3c",
        description: "A3C: worker threads send gradients of n-step actor-critic losses to one learner (notes §16)",
        train: |req| {
            let attach = |agent: A3c, fresh: bool| match &req.broker {
                Some(broker) => agent.connect_broker(broker, fresh, &broker_env_options(req)?),
                None => Ok(agent),
            };
            train_with::<A3cConfig, A3c>(
                req,
                "a3c",
                |config, env_fn, seed| attach(A3c::from_factory(config, env_fn, seed)?, true),
                |dir, env_fn| attach(A3c::load_from_factory(dir, env_fn)?, false),
            )
        },
        load: |dir, env| Ok(Box::new(A3c::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "apex",
        description: "Ape-X DQN: ε-ladder actors send prioritized n-step transitions to a central replay (notes §16)",
        train: |req| {
            let attach = |agent: Apex, fresh: bool| match &req.broker {
                Some(broker) => agent.connect_broker(broker, fresh, &broker_env_options(req)?),
                None => Ok(agent),
            };
            train_with::<ApexConfig, Apex>(
                req,
                "apex",
                |config, env_fn, seed| attach(Apex::from_factory(config, env_fn, seed)?, true),
                |dir, env_fn| attach(Apex::load_from_factory(dir, env_fn)?, false),
            )
        },
        load: |dir, env| Ok(Box::new(Apex::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "r2d2",
        description: "R2D2: recurrent Q on stored sequences with burn-in and value rescaling, Ape-X actors (notes §16)",
        train: |req| {
            let attach = |agent: R2d2, fresh: bool| match &req.broker {
                Some(broker) => agent.connect_broker(broker, fresh, &broker_env_options(req)?),
                None => Ok(agent),
            };
            train_with::<R2d2Config, R2d2>(
                req,
                "r2d2",
                |config, env_fn, seed| attach(R2d2::from_factory(config, env_fn, seed)?, true),
                |dir, env_fn| attach(R2d2::load_from_factory(dir, env_fn)?, false),
            )
        },
        load: |dir, env| Ok(Box::new(R2d2::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "trpo",
        description: "TRPO / NPG: conjugate gradient on the analytic Fisher, KL line search (notes §8.4.2, §8.5)",
        train: |req| train_with::<TrpoConfig, Trpo>(req, "trpo", Trpo::from_factory, Trpo::load_from_factory),
        load: |dir, env| Ok(Box::new(Trpo::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "online_ac",
        description: "Online one-step actor-critic: a TD(0) critic and an actor step after every transition (notes §5.2)",
        train: |req| {
            train_with::<OnlineAcConfig, OnlineAc>(
                req,
                "online_ac",
                OnlineAc::from_factory,
                OnlineAc::load_from_factory,
            )
        },
        load: |dir, env| Ok(Box::new(OnlineAc::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "bc",
        description: "Behaviour cloning on a demonstrations file (`--set dataset=FILE`); steps are gradient updates (notes §2)",
        train: |req| train_with::<BcConfig, Bc>(req, "bc", Bc::from_factory, Bc::load_from_factory),
        load: |dir, env| Ok(Box::new(Bc::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "dagger",
        description: "DAgger: the expert labels the states the BC learner visits (`--set expert=RUN_DIR`); steps are labels (notes §2.2)",
        train: |req| {
            let new = |config: DaggerConfig, env_fn: &_, seed| {
                let expert = dagger_expert(&config, env_fn)?;
                Dagger::new(config, env_fn, seed, expert)
            };
            let load = |dir: &_, env_fn: &_| Dagger::load(dir, env_fn, |config| dagger_expert(config, env_fn));
            train_with::<DaggerConfig, Dagger>(req, "dagger", new, load)
        },
        // Evaluation needs the learner alone.
        load: |dir, _env| Ok(Box::new(Bc::load(dir)?)),
    },
    AlgoEntry {
        name: "gail",
        description: "GAIL: a discriminator's reward −log(1 − D(s, a)) trained by PPO (`--set demo_path=FILE`, notes §14.7)",
        train: |req| train_with::<GailConfig, Gail>(req, "gail", Gail::from_factory, Gail::load_from_factory),
        load: |dir, env| Ok(Box::new(Gail::load_from_factory(dir, env)?)),
    },
    AlgoEntry {
        name: "gcl",
        description: "Guided cost learning: importance-sampled MaxEnt IRL with a PPO policy (`--set demo_path=FILE`, notes §14.7)",
        train: |req| train_with::<GclConfig, Gcl>(req, "gcl", Gcl::from_factory, Gcl::load_from_factory),
        load: |dir, env| Ok(Box::new(Gcl::load_from_factory(dir, env)?)),
    },
];
