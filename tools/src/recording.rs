//! Recordings: one episode of a policy rendered as a looping animated GIF, with the seed, the
//! step and the return so far drawn on every frame and the outcome on the last.
//!
//! The policy acts through [`crate::eval::Chooser`], exactly as [`stride_learner::trainer::evaluate`]
//! and `stride eval` have it act: observations normalised with the bundle's frozen
//! statistics, then the mean action (or, with [`RecordingOptions::stochastic`], a sample of the
//! Gaussian from the seed's own stream), clipped to [-1, 1] by the env. A recording of a seed
//! therefore shows the episode that evaluation scored for it.
//!
//! The env runs at 50 steps per second. Every `frame_skip`-th step is drawn (and always the
//! first and the last), each frame shown for `2 · frame_skip` centiseconds, so the GIF plays
//! in real time: the default skip 2 gives 25 frames per second with a 4 cs delay, skip 1
//! 50 frames per second with 2 cs. The last frame is held for [`FINAL_HOLD_CS`] so the
//! outcome can be read before the loop restarts.
//!
//! Frames are full size (600 × 400) and share one global palette: the renderer's exact scene
//! colours, a 6 × 6 × 6 colour cube and half-way blends of the scene colours, for the
//! anti-aliased edges. Each pixel maps to its nearest palette entry (RGB distance) through a
//! lookup table filled on first use. The episode runs on the calling thread while
//! [`RecordingOptions::render_threads`] workers draw and LZW-compress its frames, so a recording
//! holds compressed frames only (a few megabytes), and the bytes do not depend on the number
//! of workers. Measured on the 2-core development machine (release, busy): 921 frames (a
//! 920-step episode at skip 1; a 1600-step one at skip 2 has 801) took 5.1 CPU-seconds, 6.1 s
//! with one worker and 2.2 s with two, for a 3.6 MB GIF; drawing (tiny-skia) and LZW take
//! about 45 % and 30 % of the time, so downscaling to 300 × 200 would save less than half
//! of it; the frames stay full size.
//! `cargo run --release -p stride-learner --example bench_recording` measures it.

use std::path::Path;
use std::sync::Mutex;
use std::sync::mpsc::{self, SyncSender};

use crate::render;
use stride_common::env::{BipedalWalker, Env, EnvId, Outcome, WalkerConfig};
use stride_common::policy::PolicyBundle;

use crate::Error;
use crate::eval::{Actor, Chooser};
use stride_learner::runs::checkpoint::write_atomically;

mod painter;

use painter::{FrameJob, Painter, palette};

/// How long the last frame stays up, in centiseconds, before the GIF loops.
pub const FINAL_HOLD_CS: u16 = 100;

/// Largest accepted [`RecordingOptions::frame_skip`] (one frame every two seconds).
pub const MAX_FRAME_SKIP: u32 = 100;

/// What to record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RecordingOptions {
    /// Draw every `frame_skip`-th env step (1 ..= [`MAX_FRAME_SKIP`]; default 2, 25 FPS).
    pub frame_skip: u32,
    /// Sample actions from the policy's Gaussian instead of taking its mean.
    pub stochastic: bool,
    /// Stop after this many steps even if the episode goes on (the env's own time limit
    /// applies in any case).
    pub max_steps: Option<u32>,
    /// Threads that render and compress frames while the calling thread runs the episode
    /// (at least 1; default 1). The bytes do not depend on it.
    pub render_threads: usize,
}

impl Default for RecordingOptions {
    fn default() -> Self {
        Self {
            frame_skip: 2,
            stochastic: false,
            max_steps: None,
            render_threads: 1,
        }
    }
}

/// A recorded episode: its statistics and its frames, already compressed for the GIF.
#[derive(Clone, Debug)]
pub struct Recording {
    /// The episode's seed.
    pub seed: u64,
    /// Undiscounted return of the steps taken.
    pub episode_return: f64,
    /// Steps taken.
    pub length: u32,
    /// How the episode ended; `None` if [`RecordingOptions::max_steps`] stopped it first.
    pub outcome: Option<Outcome>,
    width: u16,
    height: u16,
    /// The global palette, RGB bytes.
    palette: Vec<u8>,
    /// LZW-compressed frames with their delays.
    frames: Vec<gif::Frame<'static>>,
}

impl Recording {
    /// Number of frames.
    pub fn frame_count(&self) -> usize {
        self.frames.len()
    }

    /// Frame width and height in pixels.
    pub fn size(&self) -> (u16, u16) {
        (self.width, self.height)
    }

    /// Each frame's display time in centiseconds.
    pub fn delays(&self) -> Vec<u16> {
        self.frames.iter().map(|f| f.delay).collect()
    }

    /// How the episode ended, in words (`fell`, `finished`, `time limit`, or `stopped at
    /// max steps`).
    pub fn outcome_label(&self) -> &'static str {
        outcome_label(self.outcome)
    }

    /// The animated GIF (GIF89a, looping forever).
    pub fn to_gif(&self) -> Result<Vec<u8>, Error> {
        let size: usize = self.frames.iter().map(|f| f.buffer.len() + 32).sum();
        let mut out = Vec::with_capacity(size + 1024);
        let mut encoder =
            gif::Encoder::new(&mut out, self.width, self.height, &self.palette).map_err(gif_err)?;
        encoder.set_repeat(gif::Repeat::Infinite).map_err(gif_err)?;
        for frame in &self.frames {
            encoder
                .write_lzw_pre_encoded_frame(frame)
                .map_err(gif_err)?;
        }
        encoder.into_inner().map_err(gif_err)?;
        Ok(out)
    }
}

/// Writes `recording` to `path` as an animated GIF, atomically.
pub fn write_gif(recording: &Recording, path: &Path) -> Result<(), Error> {
    write_atomically(path, &recording.to_gif()?)
}

/// Runs one episode of `bundle` on `walker` terrain from `seed` and records it (see the
/// module docs). The same arguments give the same recording, byte for byte.
pub fn record_episode(
    bundle: &PolicyBundle,
    walker: WalkerConfig,
    seed: u64,
    opts: &RecordingOptions,
) -> Result<Recording, Error> {
    if !(1..=MAX_FRAME_SKIP).contains(&opts.frame_skip) {
        return Err(stride_common::Error::InvalidConfig {
            field: "frame_skip".into(),
            reason: format!("must be 1 to {MAX_FRAME_SKIP}, got {}", opts.frame_skip),
        }
        .into());
    }
    let workers = opts.render_threads.max(1);
    let (job_tx, job_rx) = mpsc::sync_channel::<FrameJob>(2 * workers);
    let job_rx = Mutex::new(job_rx);
    let (frame_tx, frame_rx) = mpsc::channel::<(usize, gif::Frame<'static>)>();
    let episode = std::thread::scope(|scope| {
        for _ in 0..workers {
            let (job_rx, frame_tx) = (&job_rx, frame_tx.clone());
            scope.spawn(move || {
                let mut painter = Painter::new();
                loop {
                    // A poisoned lock only means another worker panicked; the queue is fine.
                    let job = job_rx.lock().unwrap_or_else(|e| e.into_inner()).recv();
                    let Ok(job) = job else { break };
                    let frame = painter.frame(&job);
                    if frame_tx.send((job.index, frame)).is_err() {
                        break;
                    }
                }
            });
        }
        // The workers stop when the episode is over and the queue is drained.
        simulate(bundle, walker, seed, opts, job_tx)
    })?;
    drop(frame_tx);
    let mut frames: Vec<(usize, gif::Frame<'static>)> = frame_rx.into_iter().collect();
    frames.sort_by_key(|(i, _)| *i);
    Ok(Recording {
        seed,
        episode_return: episode.episode_return,
        length: episode.length,
        outcome: episode.outcome,
        width: render::VIEWPORT_W as u16,
        height: render::VIEWPORT_H as u16,
        palette: palette().iter().flatten().copied().collect(),
        frames: frames.into_iter().map(|(_, f)| f).collect(),
    })
}

/// What the episode came to.
struct Episode {
    episode_return: f64,
    length: u32,
    outcome: Option<Outcome>,
}

/// Plays the episode, sending every frame to draw to `jobs`; the queue closes when it
/// returns, which lets the workers finish.
fn simulate(
    bundle: &PolicyBundle,
    walker: WalkerConfig,
    seed: u64,
    opts: &RecordingOptions,
    jobs: SyncSender<FrameJob>,
) -> Result<Episode, Error> {
    let skip = opts.frame_skip;
    let limit = opts.max_steps.unwrap_or(u32::MAX);
    let mut env = BipedalWalker::new(walker);
    let mut raw = env.reset(seed).to_vec();
    // The same choices as `stride eval` makes for this seed, sampled or not.
    let mut chooser = Chooser::new(
        Actor::Policy {
            bundle,
            stochastic: opts.stochastic,
        },
        EnvId::of_walker(&walker),
        seed,
    )?;
    let mut ep = Episode {
        episode_return: 0.0,
        length: 0,
        outcome: None,
    };
    let mut index = 0;
    loop {
        let last = env.is_done() || env.steps() >= limit;
        if last || env.steps().is_multiple_of(skip) {
            let mut lines = vec![format!(
                "seed {seed}  step {}  return {:.1}",
                env.steps(),
                ep.episode_return
            )];
            if last {
                lines.push(outcome_label(ep.outcome).to_owned());
            }
            let delay = if last {
                FINAL_HOLD_CS
            } else {
                // At most 2 · MAX_FRAME_SKIP = 200, so the cast cannot truncate.
                (2 * skip) as u16
            };
            let scene = crate::view::scene_view(&env, env.steps());
            let job = FrameJob {
                index,
                scene,
                lines,
                delay,
            };
            if jobs.send(job).is_err() {
                // Only a panicking worker closes the queue; the scope re-raises its panic.
                break;
            }
            index += 1;
        }
        if last {
            break;
        }
        let step = env.step(chooser.action(&raw)?)?;
        ep.episode_return += f64::from(step.reward);
        ep.length = env.steps();
        if step.terminated || step.truncated {
            ep.outcome = Some(Outcome::of_end(step.terminated, env.hull_position().0));
        }
        raw.copy_from_slice(&step.obs);
    }
    Ok(ep)
}

fn outcome_label(outcome: Option<Outcome>) -> &'static str {
    match outcome {
        Some(Outcome::Fell) => "fell",
        Some(Outcome::Finished) => "finished",
        Some(Outcome::TimeLimit) => "time limit",
        None => "stopped at max steps",
    }
}

fn gif_err(e: gif::EncodingError) -> Error {
    Error::Io {
        what: "encoding the GIF".into(),
        source: std::io::Error::other(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_common::env::{ACT_DIM, OBS_DIM};
    use stride_common::policy::{ActorCritic, PolicySpec};

    fn policy() -> PolicyBundle {
        let spec = PolicySpec::new(OBS_DIM, ACT_DIM, vec![16, 16]);
        PolicyBundle {
            version: 1,
            policy: ActorCritic::new(spec, 3).expect("spec"),
            obs_norm: None,
            return_stats: None,
        }
    }

    fn short(max_steps: u32, frame_skip: u32) -> RecordingOptions {
        RecordingOptions {
            frame_skip,
            max_steps: Some(max_steps),
            ..RecordingOptions::default()
        }
    }

    struct Decoded {
        width: u16,
        height: u16,
        delays: Vec<u16>,
        first_rgba: Vec<u8>,
        repeat: gif::Repeat,
    }

    fn decode(bytes: &[u8]) -> Decoded {
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::RGBA);
        let mut d = opts.read_info(bytes).expect("a GIF");
        let (width, height) = (d.width(), d.height());
        let (mut delays, mut first_rgba) = (Vec::new(), Vec::new());
        while let Some(f) = d.read_next_frame().expect("frame decodes") {
            assert_eq!((f.width, f.height), (width, height), "full frames");
            if first_rgba.is_empty() {
                first_rgba = f.buffer.to_vec();
            }
            delays.push(f.delay);
        }
        Decoded {
            width,
            height,
            delays,
            first_rgba,
            repeat: d.repeat(),
        }
    }

    #[test]
    fn a_short_episode_decodes_with_frames_size_and_delays() {
        let recording =
            record_episode(&policy(), WalkerConfig::normal(), 4, &short(20, 2)).expect("record");
        assert_eq!(recording.length, 20);
        assert_eq!(recording.outcome, None);
        assert_eq!(recording.outcome_label(), "stopped at max steps");
        let gif = decode(&recording.to_gif().expect("encode"));
        assert_eq!((gif.width, gif.height), (600, 400));
        // Steps 0, 2, ..., 20.
        assert_eq!(gif.delays.len(), 11);
        assert_eq!(recording.frame_count(), 11);
        assert!(gif.delays[..10].iter().all(|&d| d == 4), "{:?}", gif.delays);
        assert_eq!(gif.delays[10], FINAL_HOLD_CS);
        assert_eq!(gif.repeat, gif::Repeat::Infinite);
        // Skip 1 plays 50 frames per second; a step count that is not a multiple of the
        // skip still ends on the last step.
        let one = record_episode(&policy(), WalkerConfig::normal(), 4, &short(5, 1)).expect("rec");
        assert_eq!(one.delays(), [2, 2, 2, 2, 2, FINAL_HOLD_CS]);
        let odd = record_episode(&policy(), WalkerConfig::normal(), 4, &short(7, 3)).expect("rec");
        assert_eq!(odd.delays(), [6, 6, 6, FINAL_HOLD_CS]); // steps 0, 3, 6, 7
    }

    #[test]
    fn the_first_frame_is_the_rendered_scene_with_the_overlay() {
        let recording =
            record_episode(&policy(), WalkerConfig::hardcore(), 2, &short(0, 2)).expect("record");
        let gif = decode(&recording.to_gif().expect("encode"));
        let mut env = BipedalWalker::new(WalkerConfig::hardcore());
        env.reset(2);
        let want = render::render(&crate::view::scene_view(&env, 0));
        let (mut diff, mut text) = (0u64, 0usize);
        for (i, (g, w)) in gif
            .first_rgba
            .chunks_exact(4)
            .zip(want.pixels.chunks_exact(3))
            .enumerate()
        {
            let (x, y) = (i % 600, i / 600);
            if y < 48 && x < 400 {
                text += usize::from(g[..3] == [0, 0, 0] && w != [0, 0, 0]);
                continue;
            }
            diff += (0..3).map(|k| u64::from(g[k].abs_diff(w[k]))).sum::<u64>();
        }
        // Quantisation moves only anti-aliased edge pixels, and those by little.
        let mean = diff as f64 / (600.0 * 400.0 * 3.0);
        assert!(mean < 0.5, "mean channel error {mean}");
        // The overlay ("seed 2  step 0  return 0.0" and "stopped at max steps") is drawn.
        assert!(text > 300, "{text} text pixels");
    }

    #[test]
    fn the_same_seed_gives_the_same_bytes_and_another_seed_does_not() {
        let opts = short(12, 2);
        let a = record_episode(&policy(), WalkerConfig::normal(), 9, &opts).expect("record");
        let b = record_episode(&policy(), WalkerConfig::normal(), 9, &opts).expect("record");
        let c = record_episode(&policy(), WalkerConfig::normal(), 10, &opts).expect("record");
        let bytes = a.to_gif().expect("encode");
        assert_eq!(bytes, b.to_gif().expect("encode"));
        let threaded = RecordingOptions {
            render_threads: 3,
            ..opts.clone()
        };
        let t = record_episode(&policy(), WalkerConfig::normal(), 9, &threaded).expect("record");
        assert_eq!(
            bytes,
            t.to_gif().expect("encode"),
            "independent of the workers"
        );
        assert_ne!(bytes, c.to_gif().expect("encode"));
        let stochastic = RecordingOptions {
            stochastic: true,
            ..opts.clone()
        };
        let s1 = record_episode(&policy(), WalkerConfig::normal(), 9, &stochastic).expect("rec");
        let s2 = record_episode(&policy(), WalkerConfig::normal(), 9, &stochastic).expect("rec");
        assert_eq!(s1.episode_return, s2.episode_return);
        assert_ne!(s1.episode_return, a.episode_return);
    }

    #[test]
    fn the_return_matches_evaluation_and_a_fall_is_reported() {
        // A zero-action-like policy falls well within the time limit; the full episode's
        // return must equal the evaluator's for the same seed.
        let bundle = policy();
        let recording = record_episode(
            &bundle,
            WalkerConfig::normal(),
            0,
            &RecordingOptions {
                frame_skip: 10,
                ..RecordingOptions::default()
            },
        )
        .expect("record");
        // The same episode stepped by hand: frozen normalisation, the mean action.
        let mut env = BipedalWalker::new(WalkerConfig::normal());
        let mut raw = env.reset(0);
        let (mut cache, mut obs, mut action) = (
            stride_common::policy::PolicyCache::default(),
            vec![0.0; OBS_DIM],
            Vec::new(),
        );
        let (mut ret, mut len) = (0.0f64, 0u32);
        loop {
            match &bundle.obs_norm {
                Some(norm) => norm.normalize(&raw, &mut obs).expect("shape"),
                None => obs.copy_from_slice(&raw),
            }
            bundle
                .policy
                .act_deterministic(&obs, &mut cache, &mut action)
                .expect("shape");
            let step = env.step(&action).expect("valid action");
            ret += f64::from(step.reward);
            len += 1;
            raw = step.obs;
            if step.terminated || step.truncated {
                break;
            }
        }
        assert_eq!((len, ret), (recording.length, recording.episode_return));
        assert_eq!(recording.outcome, Some(Outcome::Fell));
    }

    #[test]
    fn bad_options_and_paths_are_errors() {
        let err =
            record_episode(&policy(), WalkerConfig::normal(), 0, &short(4, 0)).expect_err("skip 0");
        assert!(err.to_string().contains("frame_skip"), "{err}");
        let recording =
            record_episode(&policy(), WalkerConfig::normal(), 0, &short(2, 1)).expect("rec");
        let bad = std::env::temp_dir()
            .join("stride-no-such-dir")
            .join("x.gif");
        let err = write_gif(&recording, &bad).expect_err("missing directory");
        assert!(err.to_string().contains("stride-no-such-dir"), "{err}");
    }
}
