//! A serial run in which every rollout is trained on a fixed number of updates after it was
//! acted: the asynchronous mode's stale-sample path (`BatchAssembler::add` of an older
//! version's fragment) with the lag set, not left to timing, so one lag's effect can be
//! studied on its own and reruns give the same bits.
//!
//! ```sh
//! cargo run --release -p stride-learner --example lagged_serial -- \
//!   --config deploy/configs/bipedal-walker.toml --lag 1 [--seed S] [--total-steps N] \
//!   [--init-from CHECKPOINT [--keep-optimizer]] [--run-dir DIR] > updates.csv
//! ```
//!
//! At version `v` it acts one rollout of the config's `num_envs × num_steps` with the policy
//! of `v` and, once `lag` rollouts are waiting, trains on the oldest, acted by `v − lag`
//! (the first `lag` updates train on rollouts of version 0, which are less old). With
//! `--lag 0` this is the serial trainer's loop (`stride train-serial`): the same seeds, the
//! same bits. Rollouts still waiting when the budget is used up are not trained on. Prints one
//! CSV row per update to stdout: the update's terms, the share of samples acted by an older
//! version, the mean return and length of the last 100 finished episodes. With `--run-dir` it
//! also keeps a run directory as `stride train-serial` does (config, `updates.csv`,
//! `episodes.csv`, TensorBoard events, `last`, `best` and every tenth version's checkpoints),
//! so `stride eval`, `plot` and `results` read its runs; a fresh one only, since the waiting
//! rollouts are not in a checkpoint.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use stride_common::config::TrainConfig;
use stride_common::env::EnvConfig;
use stride_common::sampler::Sampler;
use stride_learner::ppo::{BatchAssembler, Verdict};
use stride_learner::runs::{Recorder, RunDir, StartedFrom, UpdateRecord, load_init};
use stride_learner::seeds::{ROUND_ACTOR, round_sampler};
use stride_learner::trainer::published;
use stride_learner::training_state::Books;

const USAGE: &str = "usage: lagged_serial --config FILE --lag L [--seed S] [--total-steps N] \
                     [--init-from CHECKPOINT [--keep-optimizer]] [--learner-threads T] \
                     [--run-dir DIR]";

/// Periodic checkpoints of `--run-dir`, as `stride train-serial`'s default.
const CHECKPOINT_EVERY: u64 = 10;

struct Args {
    config: PathBuf,
    lag: u64,
    seed: Option<u64>,
    total_steps: Option<u64>,
    init_from: Option<PathBuf>,
    keep_optimizer: bool,
    learner_threads: usize,
    run_dir: Option<PathBuf>,
}

fn parse_args() -> Result<Args, String> {
    let mut args = std::env::args().skip(1);
    let (mut config, mut lag, mut seed, mut total_steps, mut init_from, mut run_dir) =
        (None, None, None, None, None, None);
    let (mut keep_optimizer, mut learner_threads) = (false, 2);
    while let Some(flag) = args.next() {
        if flag == "--keep-optimizer" {
            keep_optimizer = true;
            continue;
        }
        let value = args.next().ok_or_else(|| format!("{flag} needs a value"))?;
        let number = |what: &str| -> Result<u64, String> {
            value
                .parse()
                .map_err(|_| format!("{what} must be a whole number, not {value:?}"))
        };
        match flag.as_str() {
            "--config" => config = Some(PathBuf::from(&value)),
            "--lag" => lag = Some(number("--lag")?),
            "--seed" => seed = Some(number("--seed")?),
            "--total-steps" => total_steps = Some(number("--total-steps")?),
            "--init-from" => init_from = Some(PathBuf::from(&value)),
            "--learner-threads" => learner_threads = number("--learner-threads")? as usize,
            "--run-dir" => run_dir = Some(PathBuf::from(&value)),
            _ => return Err(format!("unknown option {flag}")),
        }
    }
    if keep_optimizer && init_from.is_none() {
        return Err("--keep-optimizer needs --init-from".into());
    }
    Ok(Args {
        config: config.ok_or("--config is required")?,
        lag: lag.ok_or("--lag is required")?,
        seed,
        total_steps,
        init_from,
        keep_optimizer,
        learner_threads,
        run_dir,
    })
}

fn run(args: &Args) -> Result<(), Box<dyn std::error::Error>> {
    let text = std::fs::read_to_string(&args.config)
        .map_err(|e| format!("cannot read {}: {e}", args.config.display()))?;
    let mut cfg = TrainConfig::from_toml_str(&text)?;
    if let Some(seed) = args.seed {
        cfg.seed = seed;
    }
    if let Some(n) = args.total_steps {
        cfg.total_timesteps = n;
    }
    cfg.validate()?;
    let mut recorder = match &args.run_dir {
        None => None,
        Some(path) => {
            let dir = RunDir::new(path);
            if dir.latest_checkpoint()?.is_some() {
                return Err(format!(
                    "{} holds a run; lagged_serial starts fresh runs only",
                    path.display()
                )
                .into());
            }
            dir.prepare(&cfg)?;
            let started_from = args
                .init_from
                .as_deref()
                .map(|path| StartedFrom::new(path, args.keep_optimizer));
            Some(Recorder::open(dir, None, CHECKPOINT_EVERY, started_from)?)
        }
    };
    let mut sampler = Sampler::new(EnvConfig::new(cfg.env_id), round_sampler(&cfg, 0))?;
    let (od, ad) = (sampler.obs_dim(), sampler.act_dim());
    let mut asm = match &args.init_from {
        None => BatchAssembler::new(&cfg, od, ad, args.lag)?,
        Some(path) => BatchAssembler::init_from(
            &cfg,
            od,
            ad,
            args.lag,
            load_init(path, args.keep_optimizer)?,
        )?,
    };
    asm.set_learner_threads(args.learner_threads);
    let mut acting = published(&asm.bundle())?;
    sampler.set_variation(&asm.variation());
    let mut waiting = VecDeque::new();
    let mut books = Books::default();
    println!(
        "version,env_steps,policy_loss,value_loss,entropy,approx_kl,clipfrac,grad_norm,\
         stale_share,behaviour_kl,mean_return,mean_length"
    );
    let started = Instant::now();
    while !asm.finished() {
        let fragment = sampler.next_fragment(&acting)?;
        books.book_episodes(&fragment.episodes);
        if let Some(r) = recorder.as_mut() {
            r.episodes(
                asm.env_steps(),
                acting.version,
                ROUND_ACTOR,
                &fragment.episodes,
            );
        }
        waiting.push_back(fragment);
        if waiting.len() as u64 <= args.lag {
            continue;
        }
        let oldest = waiting.pop_front().expect("a rollout is waiting");
        match asm.add(&oldest)? {
            Verdict::Accepted { .. } => {}
            other => return Err(format!("a rollout within the lag was refused: {other:?}").into()),
        }
        let update_started = Instant::now();
        let s = asm.update()?;
        acting = published(&asm.bundle())?;
        sampler.set_variation(&asm.variation());
        let recent = books.recent_means();
        if let Some(r) = recorder.as_mut() {
            books.env_steps = asm.env_steps();
            books.updates += 1;
            books.update_seconds_total += update_started.elapsed().as_secs_f64();
            let record = UpdateRecord {
                state: asm.state(),
                books: books.clone(),
                stats: s,
                sps: asm.env_steps() as f64 / started.elapsed().as_secs_f64().max(1e-9),
                recent,
                actors: 1,
            };
            r.update(record)
                .map_err(|e| format!("cannot write the run directory: {e}"))?;
        }
        let (ret, len) = recent.unwrap_or((0.0, 0.0));
        println!(
            "{},{},{},{},{},{},{},{},{},{},{:.3},{:.1}",
            asm.version(),
            asm.env_steps(),
            s.policy_loss,
            s.value_loss,
            s.entropy,
            s.approx_kl,
            s.clipfrac,
            s.grad_norm,
            s.stale_share,
            s.behaviour_kl,
            ret,
            len
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("lagged_serial: {e}\n{USAGE}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("lagged_serial: {e}");
            ExitCode::FAILURE
        }
    }
}
