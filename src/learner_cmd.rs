//! `stride learner`: serves the learner on an address until stopped.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use stride_common::config::TrainConfig;
use stride_learner::runs::{RunDir, load_init};
use stride_learner::service::{
    DEFAULT_FRAGMENT_STEPS, DEFAULT_MAX_POLICY_LAG, LearnerConfig, Preemption, TlsPaths,
};
use tokio_util::sync::CancellationToken;

use crate::service_cli::TokenArgs;

/// The preset `stride learner` and `stride train` use without `--config`.
pub const DEFAULT_CONFIG: &str = include_str!("../deploy/configs/bipedal-walker.toml");

/// Options of `stride learner`.
#[derive(Args, Clone, Debug)]
pub struct LearnerArgs {
    /// Address to listen on; port 0 picks a free port (the bound address is printed).
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub service: ServiceArgs,
    #[command(flatten)]
    pub token: TokenArgs,
    /// PEM certificate chain for TLS (with --tls-key); without it the learner speaks plain
    /// HTTP/2.
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key for TLS.
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
}

/// What a command trains and where it keeps the run: shared by `stride learner`,
/// `stride train` and `stride train-serial`.
#[derive(Args, Clone, Debug)]
pub struct RunArgs {
    /// TOML training config; default: the embedded deploy/configs/bipedal-walker.toml.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Env steps to train for (overrides the config's total_timesteps).
    #[arg(long)]
    pub total_steps: Option<u64>,
    /// Run seed (overrides the config's seed).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run directory for the config, metrics (updates.csv, episodes.csv, TensorBoard events)
    /// and checkpoints. If it already holds a checkpoint of this config, the run resumes
    /// from it (so a restarted learner never loses a run).
    #[arg(long, conflicts_with = "resume")]
    pub run_dir: Option<PathBuf>,
    /// Resume the run in this directory: like --run-dir, but the directory must hold a
    /// checkpoint, and its saved config is used unless --config is given.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Keep a checkpoint every this many updates, besides `last` (every update) and `best`.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    pub checkpoint_every: u64,
    /// Start a fresh run from a trained policy instead of a random one (fine-tuning, e.g.
    /// Hardcore from a v3 policy): a checkpoint file (runs/NAME/checkpoints/best.ckpt), a run
    /// directory (its newest good checkpoint) or a policy bundle. Its weights, log-std and
    /// observation and return statistics are taken over; the config's network and
    /// normalisation switches must match it. Version, steps, budget, seeds and schedules
    /// start afresh; a run that resumes ignores it.
    #[arg(long, conflicts_with = "resume")]
    pub init_from: Option<PathBuf>,
    /// With --init-from: keep its Adam moments too, instead of a fresh optimiser.
    #[arg(long, requires = "init_from")]
    pub keep_optimizer: bool,
}

/// A positive, finite number.
fn positive_f32(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v > 0.0 && v.is_finite() => Ok(v),
        Ok(v) => Err(format!("{v} is not a positive number")),
        Err(e) => Err(e.to_string()),
    }
}

/// A share of a batch: a number in (0, 1].
fn batch_share(s: &str) -> Result<f32, String> {
    match s.parse::<f32>() {
        Ok(v) if v > 0.0 && v <= 1.0 => Ok(v),
        Ok(v) => Err(format!("{v} is not in (0, 1]")),
        Err(e) => Err(e.to_string()),
    }
}

/// The deadline of a preempting round unless --round-deadline says otherwise.
const DEFAULT_ROUND_DEADLINE_S: f32 = 10.0;

/// How the learner service trains: options of `stride learner` and `stride train`.
#[derive(Args, Clone, Debug)]
pub struct ServiceArgs {
    /// Fragments from a policy more than this many versions old are dropped. 0 keeps PPO
    /// on-policy (work the actors do during an update is discarded); above 0 older
    /// fragments are trained on with importance weights to the policy that acted them
    /// (V-trace targets, decoupled PPO's clip; docs/design-choices.md).
    #[arg(long, default_value_t = DEFAULT_MAX_POLICY_LAG)]
    pub max_policy_lag: u64,
    /// Also drop a fragment from an older policy when the estimated KL divergence between
    /// that policy and the current one, over the fragment's steps, exceeds this (default:
    /// only the lag bounds them, and an estimate that is not finite). Dropped fragments are
    /// counted per actor (`stride status`: diverged).
    #[arg(long, value_parser = positive_f32)]
    pub max_behaviour_kl: Option<f32>,
    /// Steps per env in one rollout fragment [default: 256, or the config's num_steps with
    /// --reproducible or preempting rounds]. `stride train` uses it only with
    /// --asynchronous: its synchronous rounds step whole num_steps rollouts, and it refuses
    /// another value without --asynchronous.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub fragment_steps: Option<u32>,
    /// Synchronous, reproducible rounds: the learner hands each actor env slots (the config's
    /// num_envs in all), waits for every slot's fragment and trains on them in slot order,
    /// so the same config and seed give bit-identical weights however many actors run it.
    /// Needs --fragment-steps equal to the config's num_steps (its default here).
    #[arg(long)]
    pub reproducible: bool,
    /// Preempting synchronous rounds, for fleets with slow or failing actors (not
    /// reproducible): actors still act one fragment per policy version and wait for the
    /// next, but the learner updates as soon as fragments of the current version hold this
    /// share (0 < S <= 1) of what the round is owed (one fragment from each actor that is
    /// streaming or joining), or the PPO batch is full, or --round-deadline has passed.
    /// Actors may join and leave. Late fragments are trained on in the next round within
    /// --max-policy-lag, and dropped and counted per actor beyond it.
    #[arg(long, value_parser = batch_share, conflicts_with = "reproducible")]
    pub round_share: Option<f32>,
    /// Preempting rounds: the most seconds a round waits after its first fragment arrived,
    /// so a dead actor stalls training for at most this long [default: 10; given alone it
    /// selects preempting rounds of share 1]
    #[arg(long, value_parser = positive_f32, conflicts_with = "reproducible")]
    pub round_deadline: Option<f32>,
    #[command(flatten)]
    pub threads: LearnerThreads,
}

/// Threads of the PPO update: shared by the commands that train.
#[derive(Args, Clone, Debug)]
pub struct LearnerThreads {
    /// Threads of each PPO update: 1, or 2 to differentiate and step the actor and the
    /// critic side by side (more count as 2). The trained weights are the same bits either
    /// way [default: 2 in synchronous rounds on a machine with at least 2 cores, where the
    /// actors wait out each update; else 1, as asynchronous actors keep the cores busy]
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
    pub learner_threads: Option<u64>,
}

impl LearnerThreads {
    /// The thread count: the flag's, else 2 for `synchronous` rounds where there are at
    /// least 2 cores, else 1 (docs/design-choices.md).
    pub fn count(&self, synchronous: bool) -> usize {
        match self.learner_threads {
            Some(n) => usize::try_from(n).unwrap_or(2).min(2),
            None if synchronous => {
                std::thread::available_parallelism().map_or(1, |n| n.get().min(2))
            }
            None => 1,
        }
    }
}

impl RunArgs {
    /// --init-from's path and --keep-optimizer, if a trained policy is to start the run.
    pub fn init_from(&self) -> Option<(&std::path::Path, bool)> {
        self.init_from
            .as_deref()
            .map(|path| (path, self.keep_optimizer))
    }

    /// The training config: the file (or the embedded preset) with the overrides applied.
    pub fn train_config(&self) -> anyhow::Result<TrainConfig> {
        let saved = self
            .resume
            .as_ref()
            .map(|dir| RunDir::new(dir).config_path());
        if let (Some(dir), Some(path)) = (&self.resume, &saved)
            && !path.exists()
        {
            bail!(
                "--resume {}: not a run directory (it has no config.toml)",
                dir.display()
            );
        }
        let file = self.config.as_ref().or(saved.as_ref());
        let text = match file {
            Some(path) => std::fs::read_to_string(path)
                .with_context(|| format!("reading the config {}", path.display()))?,
            None => DEFAULT_CONFIG.to_owned(),
        };
        let mut config = TrainConfig::from_toml_str(&text).with_context(|| match file {
            Some(path) => format!("in {}", path.display()),
            None => "in the embedded bipedal-walker.toml".to_owned(),
        })?;
        if let Some(steps) = self.total_steps {
            config.total_timesteps = steps;
        }
        if let Some(seed) = self.seed {
            config.seed = seed;
        }
        config.validate().context("invalid training config")?;
        if let Some((path, keep_optimizer)) = self.init_from() {
            // Refused here, before any run directory or process exists.
            let init = load_init(path, keep_optimizer)
                .with_context(|| format!("--init-from {}", path.display()))?;
            let (have, want) = (
                init.bundle.policy.spec(),
                &config.policy_spec(config.env_id.obs_dim(), config.env_id.act_dim()),
            );
            if have != want {
                bail!(
                    "--init-from {}: its policy is {have:?}, the config asks for {want:?}; a policy \
                     starts only a run of its own shape",
                    path.display()
                );
            }
        }
        Ok(config)
    }
}

impl ServiceArgs {
    /// Preempting rounds, if --round-share or --round-deadline asks for them.
    pub fn preemption(&self) -> Option<Preemption> {
        if self.round_share.is_none() && self.round_deadline.is_none() {
            return None;
        }
        Some(Preemption {
            share: self.round_share.unwrap_or(1.0),
            deadline: Duration::from_secs_f32(
                self.round_deadline.unwrap_or(DEFAULT_ROUND_DEADLINE_S),
            ),
        })
    }

    /// The learner configuration of `run` for `listen` and `token`.
    pub fn learner_config(
        &self,
        run: &RunArgs,
        listen: SocketAddr,
        token: String,
    ) -> anyhow::Result<LearnerConfig> {
        let train = run.train_config()?;
        let fragment_steps = match self.fragment_steps {
            Some(steps) => steps,
            // A synchronous round (reproducible or preempting) is one PPO batch when the
            // fleet holds num_envs copies: whole num_steps rollouts.
            None if self.reproducible || self.preemption().is_some() => {
                u32::try_from(train.num_steps).context("num_steps is too large")?
            }
            None => DEFAULT_FRAGMENT_STEPS,
        };
        let mut config = LearnerConfig::new(listen, train, token);
        config.max_policy_lag = self.max_policy_lag;
        config.max_behaviour_kl = self.max_behaviour_kl;
        config.fragment_steps = fragment_steps;
        config.run_dir = run.run_dir()?;
        config.init_from.clone_from(&run.init_from);
        config.keep_optimizer = run.keep_optimizer;
        config.checkpoint_every = run.checkpoint_every;
        config.reproducible = self.reproducible;
        config.preempt = self.preemption();
        config.learner_threads = self.threads.count(config.synchronous());
        config.validate().context("invalid learner options")?;
        Ok(config)
    }
}

impl RunArgs {
    /// The run directory: --resume's (which must hold a checkpoint) or --run-dir's.
    pub fn run_dir(&self) -> anyhow::Result<Option<PathBuf>> {
        if let Some(dir) = &self.resume {
            match RunDir::new(dir).latest_checkpoint() {
                Ok(Some(_)) => {}
                Ok(None) => bail!(
                    "--resume {}: no checkpoint there to resume from",
                    dir.display()
                ),
                Err(e) => return Err(anyhow::Error::new(e).context("--resume")),
            }
            return Ok(Some(dir.clone()));
        }
        Ok(self.run_dir.clone())
    }

    /// The run directory of `stride train` and `stride train-serial`: --resume's or
    /// --run-dir's, else `runs/<name>` (default name `<env>-seed<S>-<unix time>`).
    pub fn run_dir_or_named(
        &self,
        name: Option<&str>,
        train: &TrainConfig,
    ) -> anyhow::Result<PathBuf> {
        if let Some(dir) = self.run_dir()? {
            return Ok(dir);
        }
        let name = name.map_or_else(
            || {
                let secs = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map_or(0, |d| d.as_secs());
                format!("{}-seed{}-{secs}", train.env_id, train.seed)
            },
            str::to_owned,
        );
        if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
            bail!("--name must be a plain folder name, got {name:?}");
        }
        Ok(PathBuf::from("runs").join(name))
    }
}

/// Runs the learner until ctrl-c, SIGTERM, or the update thread fails.
pub async fn run(args: &LearnerArgs, shutdown: CancellationToken) -> anyhow::Result<()> {
    let mut config = args
        .service
        .learner_config(&args.run, args.listen, args.token.resolve()?)?;
    if let (Some(cert), Some(key)) = (&args.tls_cert, &args.tls_key) {
        config.tls = Some(TlsPaths {
            cert: cert.clone(),
            key: key.clone(),
        });
    }
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .with_context(|| format!("cannot listen on {}", args.listen))?;
    let addr = listener.local_addr().context("reading the bound address")?;
    println!("learner listening on {addr}");
    stride_learner::service::serve(listener, config, shutdown).await
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    /// The learner's options alone, as `stride learner` parses them.
    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        learner: LearnerArgs,
    }

    fn learner_config(args: &[&str]) -> LearnerConfig {
        let cli = Cli::try_parse_from(std::iter::once("learner").chain(args.iter().copied()))
            .expect("arguments parse");
        cli.learner
            .service
            .learner_config(&cli.learner.run, cli.learner.listen, "t".into())
            .expect("a valid config")
    }

    #[test]
    fn fragment_steps_default_to_256_or_to_num_steps_when_reproducible() {
        assert_eq!(learner_config(&[]).fragment_steps, DEFAULT_FRAGMENT_STEPS);
        assert_eq!(DEFAULT_FRAGMENT_STEPS, 256);
        let reproducible = learner_config(&["--reproducible"]);
        assert_eq!(
            reproducible.fragment_steps as usize, reproducible.train.num_steps,
            "a reproducible round is one batch of whole rollouts"
        );
        assert_eq!(
            learner_config(&["--fragment-steps", "32"]).fragment_steps,
            32
        );
    }

    #[test]
    fn learner_threads_are_one_or_two() {
        let threads = |args: &[&str]| learner_config(args).learner_threads;
        assert_eq!(threads(&["--learner-threads", "1"]), 1);
        assert_eq!(threads(&["--learner-threads", "2"]), 2);
        assert_eq!(threads(&["--learner-threads", "16"]), 2, "more count as 2");
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert_eq!(
            threads(&[]),
            1,
            "asynchronous by default for stride learner"
        );
        assert_eq!(threads(&["--reproducible"]), cores.min(2));
        let cli = Cli::try_parse_from(["learner", "--learner-threads", "0"]);
        assert!(cli.is_err(), "0 threads are refused");
    }

    #[test]
    fn the_command_line_and_the_library_default_to_the_same_policy_lag() {
        let cli = learner_config(&[]);
        let library = LearnerConfig::new(cli.listen, cli.train.clone(), "t");
        assert_eq!(cli.max_policy_lag, library.max_policy_lag);
        assert_eq!(cli.max_policy_lag, 0, "on-policy by default");
        assert_eq!(learner_config(&["--max-policy-lag", "2"]).max_policy_lag, 2);
    }

    #[test]
    fn the_kl_bound_is_off_by_default_and_must_be_positive() {
        assert_eq!(learner_config(&[]).max_behaviour_kl, None);
        assert_eq!(
            learner_config(&["--max-behaviour-kl", "0.05"]).max_behaviour_kl,
            Some(0.05)
        );
        for bad in ["0", "-1", "nan", "inf", "x"] {
            let cli = Cli::try_parse_from(["learner", "--max-behaviour-kl", bad]);
            assert!(cli.is_err(), "{bad} is refused");
        }
    }
}
