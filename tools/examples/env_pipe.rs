//! stride's vectorised env over standard input and output, for reference tools in other
//! languages: `tools/gym-reference/stride_vec_env.py` drives it as a Stable-Baselines3
//! `VecEnv`, so that SB3's PPO can train on stride's env as it trains on Gymnasium's.
//!
//! ```sh
//! cargo build --release -p stride-tools --example env_pipe
//! target/release/examples/env_pipe --env BipedalWalker-v3 --num-envs 32 --seed 1
//! ```
//!
//! The protocol, little-endian throughout. On start the program writes three `u32`
//! (copies `N`, observation width `D`, action width `A`) and the `N × D` `f32` first
//! observations. Then, for every `N × A` `f32` actions it reads, it steps every copy once
//! (a finished episode's copy is reset with its next seed, as [`VecEnv`] does) and writes,
//! per copy, `D + D + 3` `f32`: the observation to act on next, the episode's final
//! observation (zeros where the episode runs on), the reward, and the terminated and
//! truncated flags as 0 or 1. It exits at the end of its input; an action that is not
//! finite, or input that is not a whole number of action rows, is an error on standard
//! error and exit code 1.
//!
//! Episode `j` of copy `k` is seeded `seed + j·N + k` ([`VecEnv::new`]).

use std::io::{BufReader, BufWriter, Read, Write};

use anyhow::{Context, bail};
use stride_common::env::{EnvConfig, EnvId, VecEnv};

fn main() -> anyhow::Result<()> {
    let mut env_id = EnvId::BipedalWalker;
    let mut num_envs = 1usize;
    let mut seed = 0u64;
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut value = || args.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--env" => env_id = value()?.parse()?,
            "--num-envs" => num_envs = value()?.parse().context("--num-envs")?,
            "--seed" => seed = value()?.parse().context("--seed")?,
            "--help" | "-h" => {
                println!(
                    "env_pipe [--env ID] [--num-envs N] [--seed S]: stride's vectorised env \
                     over stdin/stdout (protocol: tools/examples/env_pipe.rs)"
                );
                return Ok(());
            }
            other => bail!("unknown argument {other} (try --help)"),
        }
    }
    if num_envs == 0 {
        bail!("--num-envs must be at least 1");
    }
    let mut env = VecEnv::new(EnvConfig::new(env_id), num_envs, seed);
    let (d, a) = (env.obs_dim(), env.act_dim());
    let mut input = BufReader::new(std::io::stdin().lock());
    let mut output = BufWriter::new(std::io::stdout().lock());
    for n in [num_envs, d, a] {
        output.write_all(&u32::try_from(n)?.to_le_bytes())?;
    }
    write_f32s(&mut output, env.observations())?;
    output.flush()?;

    let mut bytes = vec![0u8; num_envs * a * 4];
    let mut actions = vec![0f32; num_envs * a];
    let mut row = Vec::with_capacity(num_envs * (2 * d + 3));
    while read_whole(&mut input, &mut bytes)? {
        for (x, b) in actions.iter_mut().zip(bytes.chunks_exact(4)) {
            *x = f32::from_le_bytes(b.try_into()?);
        }
        // `VecEnv::step` refuses a wrong-length or non-finite action before any copy moves.
        let step = env.step(&actions)?;
        row.clear();
        for k in 0..num_envs {
            row.extend_from_slice(&step.obs[k * d..(k + 1) * d]);
            match &step.final_obs[k] {
                Some(o) => row.extend_from_slice(o),
                None => row.extend(std::iter::repeat_n(0.0, d)),
            }
            row.push(step.rewards[k]);
            row.push(f32::from(u8::from(step.terminated[k])));
            row.push(f32::from(u8::from(step.truncated[k])));
        }
        write_f32s(&mut output, &row)?;
        output.flush()?;
    }
    Ok(())
}

/// Fills `buf` from `input`: `false` at a clean end of input before the first byte.
fn read_whole(input: &mut impl Read, buf: &mut [u8]) -> anyhow::Result<bool> {
    let mut got = 0;
    while got < buf.len() {
        match input.read(&mut buf[got..])? {
            0 if got == 0 => return Ok(false),
            0 => bail!("input ended {got} bytes into a row of {} bytes", buf.len()),
            n => got += n,
        }
    }
    Ok(true)
}

fn write_f32s(output: &mut impl Write, values: &[f32]) -> anyhow::Result<()> {
    for x in values {
        output.write_all(&x.to_le_bytes())?;
    }
    Ok(())
}
