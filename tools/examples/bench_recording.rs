//! Benchmark (not a test): how long recording and encoding one episode's GIF takes.
//!
//! ```sh
//! cargo run --release -p stride-tools --example bench_recording -- POLICY [SEED] [FRAME_SKIP] [RENDER_THREADS] [hardcore]
//! ```
//!
//! `POLICY` is anything `stride render --checkpoint` takes; `RENDER_THREADS` (default 1) draw
//! and compress frames beside the thread that runs the episode. Prints the episode, the frame
//! count, the GIF's size, and the seconds spent recording (simulation, rendering, palette
//! mapping and LZW compression) and assembling the file.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use stride_common::env::WalkerConfig;
use stride_learner::runs::load_policy;
use stride_tools::recording::{RecordingOptions, record_episode};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let policy = PathBuf::from(
        args.first()
            .context("usage: bench_recording POLICY [SEED] [SKIP] [THREADS] [hardcore]")?,
    );
    let seed: u64 = args.get(1).map_or(Ok(0), |s| s.parse()).context("SEED")?;
    let frame_skip: u32 = args
        .get(2)
        .map_or(Ok(2), |s| s.parse())
        .context("FRAME_SKIP")?;
    let render_threads: usize = args
        .get(3)
        .map_or(Ok(1), |s| s.parse())
        .context("THREADS")?;
    let walker = if args.get(4).is_some_and(|s| s == "hardcore") {
        WalkerConfig::hardcore()
    } else {
        WalkerConfig::normal()
    };
    let bundle = load_policy(&policy).with_context(|| format!("loading {}", policy.display()))?;
    let opts = RecordingOptions {
        frame_skip,
        render_threads,
        ..RecordingOptions::default()
    };
    let start = Instant::now();
    let recording = record_episode(&bundle, walker, seed, &opts)?;
    let recorded = start.elapsed().as_secs_f64();
    let start = Instant::now();
    let gif = recording.to_gif()?;
    let assembled = start.elapsed().as_secs_f64();
    let frames = recording.frame_count();
    println!(
        "seed {seed}: {} steps, return {:.1}, {}; {frames} frames of {:?}, GIF {:.2} MB; \
         record {recorded:.2} s ({:.2} ms/frame), assemble {assembled:.3} s",
        recording.length,
        recording.episode_return,
        recording.outcome_label(),
        recording.size(),
        gif.len() as f64 / 1e6,
        1e3 * recorded / frames as f64,
    );
    Ok(())
}
