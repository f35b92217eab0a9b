//! Replays: one episode of a policy rendered as a looping animated GIF, with the seed, the
//! step and the return so far drawn on every frame and the outcome on the last.
//!
//! The policy acts exactly as [`crate::trainer::evaluate`] has it act: observations
//! normalised with the bundle's frozen statistics, then the mean action (or, with
//! [`ReplayOptions::stochastic`], a sample of the Gaussian), clipped to [-1, 1] by the env. A
//! replay therefore shows the behaviour that evaluation scores.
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
//! [`ReplayOptions::render_threads`] workers draw and LZW-compress its frames, so a recording
//! holds compressed frames only (a few megabytes), and the bytes do not depend on the number
//! of workers. Measured on the 2-core development machine (release, busy): 921 frames (a
//! 920-step episode at skip 1; a 1600-step one at skip 2 has 801) took 5.1 CPU-seconds, 6.1 s
//! with one worker and 2.2 s with two, for a 3.6 MB GIF; drawing (tiny-skia) and LZW take
//! about 45 % and 30 % of the time, so downscaling to 300 × 200 would save less than half
//! of it; the frames stay full size.
//! `cargo run --release -p stride-learner --example bench_replay` measures it.

use std::borrow::Cow;
use std::path::Path;
use std::sync::Mutex;
use std::sync::mpsc::{self, SyncSender};

use stride_common::env::constants::{ACT_DIM, FINISH_X, OBS_DIM};
use stride_common::env::{BipedalWalker, Env, Outcome, WalkerConfig};
use stride_common::policy::{ActOutput, PolicyBundle, PolicyCache, rng_from_seed};
use stride_common::render::{self, Frame, SceneView};
use stride_common::text::{draw_text, text_height, text_width};
use tiny_skia::{Color, Pixmap};

use crate::Error;
use crate::runs::checkpoint::write_atomically;

/// How long the last frame stays up, in centiseconds, before the GIF loops.
pub const FINAL_HOLD_CS: u16 = 100;

/// Largest accepted [`ReplayOptions::frame_skip`] (one frame every two seconds).
pub const MAX_FRAME_SKIP: u32 = 100;

/// Separates the action-sampling stream of a stochastic replay from other uses of its seed.
const SAMPLING_STREAM: u64 = 0x5245_504C_4159;

/// Scale of the overlay's 8 × 8 glyphs.
const TEXT_SCALE: u32 = 2;

/// Distance of the overlay from the frame's top-left corner, in pixels.
const TEXT_MARGIN: u32 = 8;

/// What to record.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReplayOptions {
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

impl Default for ReplayOptions {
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
pub struct Replay {
    /// The episode's seed.
    pub seed: u64,
    /// Undiscounted return of the steps taken.
    pub episode_return: f64,
    /// Steps taken.
    pub length: u32,
    /// How the episode ended; `None` if [`ReplayOptions::max_steps`] stopped it first.
    pub outcome: Option<Outcome>,
    width: u16,
    height: u16,
    /// The global palette, RGB bytes.
    palette: Vec<u8>,
    /// LZW-compressed frames with their delays.
    frames: Vec<gif::Frame<'static>>,
}

impl Replay {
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

/// Writes `replay` to `path` as an animated GIF, atomically.
pub fn write_gif(replay: &Replay, path: &Path) -> Result<(), Error> {
    write_atomically(path, &replay.to_gif()?)
}

/// Runs one episode of `bundle` on `walker` terrain from `seed` and records it (see the
/// module docs). The same arguments give the same replay, byte for byte.
pub fn record_episode(
    bundle: &PolicyBundle,
    walker: WalkerConfig,
    seed: u64,
    opts: &ReplayOptions,
) -> Result<Replay, Error> {
    let spec = bundle.policy.spec();
    if (spec.obs_dim, spec.act_dim) != (OBS_DIM, ACT_DIM) {
        return Err(Error::EnvMismatch(format!(
            "the walker is {OBS_DIM}x{ACT_DIM}, the policy {}x{}",
            spec.obs_dim, spec.act_dim
        )));
    }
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
    Ok(Replay {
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

/// A frame to draw: the scene, the overlay and how long it stays up.
struct FrameJob {
    index: usize,
    scene: SceneView,
    lines: Vec<String>,
    delay: u16,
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
    opts: &ReplayOptions,
    jobs: SyncSender<FrameJob>,
) -> Result<Episode, Error> {
    let skip = opts.frame_skip;
    let limit = opts.max_steps.unwrap_or(u32::MAX);
    let mut env = BipedalWalker::new(walker);
    let mut raw = env.reset(seed).to_vec();
    let mut obs = raw.clone();
    let (mut cache, mut actions, mut sampled) =
        (PolicyCache::default(), Vec::new(), ActOutput::default());
    let mut rng = rng_from_seed(seed, SAMPLING_STREAM);
    let mut ep = Episode {
        episode_return: 0.0,
        length: 0,
        outcome: None,
    };
    let mut index = 0;
    loop {
        let last = env.is_done() || env.steps() >= limit;
        if last || env.steps() % skip == 0 {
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
            let scene = env.scene_view(env.steps());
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
        match &bundle.obs_norm {
            Some(norm) => norm.normalize(&raw, &mut obs)?,
            None => obs.copy_from_slice(&raw),
        }
        if opts.stochastic {
            bundle
                .policy
                .act(&obs, &mut rng, &mut cache, &mut sampled)?;
            actions.clone_from(&sampled.actions);
        } else {
            bundle
                .policy
                .act_deterministic(&obs, &mut cache, &mut actions)?;
        }
        let step = env.step(&actions)?;
        ep.episode_return += f64::from(step.reward);
        ep.length = env.steps();
        if step.terminated || step.truncated {
            ep.outcome = Some(outcome_of(step.terminated, env.hull_position().0));
        }
        raw.copy_from_slice(&step.obs);
    }
    Ok(ep)
}

/// How an episode that just ended did, as `VecEnv` classifies it: a termination past the
/// finish line is a finish, any other termination a fall, the time limit otherwise.
fn outcome_of(terminated: bool, final_x: f32) -> Outcome {
    if !terminated {
        Outcome::TimeLimit
    } else if final_x > FINISH_X {
        Outcome::Finished
    } else {
        Outcome::Fell
    }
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

/// Palette index that marks an unfilled lookup-table entry; the palette holds at most 255
/// colours so that it never names a real one.
const UNSET: u8 = 255;

/// The GIF's global palette: the renderer's scene colours, a 6 × 6 × 6 cube, then half-way
/// blends of pairs of scene colours (anti-aliased edges), up to 255 entries.
fn palette() -> Vec<[u8; 3]> {
    let keys = [
        render::SKY,
        render::GROUND,
        render::TERRAIN_EDGE_EVEN,
        render::TERRAIN_EDGE_ODD,
        render::HULL_FILL,
        render::HULL_OUTLINE,
        render::LEG_MINUS_FILL,
        render::LEG_MINUS_OUTLINE,
        render::LEG_PLUS_FILL,
        render::LEG_PLUS_OUTLINE,
        render::CLOUD,
        render::OBSTACLE_FILL,
        render::OBSTACLE_OUTLINE,
        render::LIDAR,
        render::FLAG_FILL,
        render::FLAG_OUTLINE,
        render::BACKGROUND,
    ];
    let mut palette: Vec<[u8; 3]> = Vec::with_capacity(usize::from(UNSET));
    let mut add = |c: [u8; 3]| {
        if palette.len() < usize::from(UNSET) && !palette.contains(&c) {
            palette.push(c);
        }
    };
    keys.iter().for_each(|&c| add(c));
    for r in 0..6u8 {
        for g in 0..6u8 {
            for b in 0..6u8 {
                add([r * 51, g * 51, b * 51]);
            }
        }
    }
    // Sky and ground come first, so their blends, the most common edges, get the slots.
    for (i, a) in keys.iter().enumerate() {
        for b in &keys[i + 1..] {
            add(std::array::from_fn(|k| {
                ((u16::from(a[k]) + u16::from(b[k])) / 2) as u8
            }));
        }
    }
    palette
}

/// Draws frames with their overlay and turns them into palette indices; one per worker.
struct Painter {
    palette: Vec<[u8; 3]>,
    /// Palette index of every 24-bit colour, [`UNSET`] until first seen.
    lut: Vec<u8>,
}

impl Painter {
    fn new() -> Self {
        Self {
            palette: palette(),
            lut: vec![UNSET; 1 << 24],
        }
    }

    /// The palette entry nearest to `rgb` (squared RGB distance), memoised.
    fn index(&mut self, rgb: [u8; 3]) -> u8 {
        let key = (usize::from(rgb[0]) << 16) | (usize::from(rgb[1]) << 8) | usize::from(rgb[2]);
        let cached = self.lut[key];
        if cached != UNSET {
            return cached;
        }
        let d = |p: &[u8; 3]| -> i32 {
            (0..3)
                .map(|k| (i32::from(p[k]) - i32::from(rgb[k])).pow(2))
                .sum()
        };
        let best = (0..self.palette.len())
            .min_by_key(|&i| d(&self.palette[i]))
            .unwrap_or(0);
        // The palette holds at most 255 entries, so the index fits a u8 below UNSET.
        let best = best as u8;
        self.lut[key] = best;
        best
    }

    /// Renders the job's scene, writes its lines in the top-left corner, and compresses the
    /// frame.
    fn frame(&mut self, job: &FrameJob) -> gif::Frame<'static> {
        let Frame {
            width,
            height,
            pixels,
        } = render::render(&job.scene);
        // Runs of one colour are the rule (sky, ground), so the last lookup is kept.
        let mut last = ([0u8; 3], self.index([0, 0, 0]));
        let mut indices: Vec<u8> = Vec::with_capacity(pixels.len() / 3);
        for p in pixels.chunks_exact(3) {
            let rgb = [p[0], p[1], p[2]];
            if rgb != last.0 {
                last = (rgb, self.index(rgb));
            }
            indices.push(last.1);
        }
        // The text is drawn into a small transparent pixmap and its opaque pixels set to
        // black in the indexed frame, which spares converting the whole frame to RGBA.
        let line_h = text_height(TEXT_SCALE) + 4;
        let lines = &job.lines;
        let text_w = lines
            .iter()
            .map(|l| text_width(l, TEXT_SCALE))
            .max()
            .unwrap_or(0);
        let text_h = line_h * lines.len() as u32;
        if let Some(mut overlay) =
            Pixmap::new(text_w.min(width.saturating_sub(TEXT_MARGIN)), text_h)
        {
            for (i, line) in lines.iter().enumerate() {
                let y = i as i32 * line_h as i32;
                draw_text(&mut overlay, 0, y, line, TEXT_SCALE, Color::BLACK);
            }
            let black = self.index([0, 0, 0]);
            let ow = overlay.width() as usize;
            for (k, p) in overlay.pixels().iter().enumerate() {
                if p.alpha() != 0 {
                    let (x, y) = (TEXT_MARGIN as usize + k % ow, TEXT_MARGIN as usize + k / ow);
                    if let Some(i) = indices.get_mut(y * width as usize + x) {
                        *i = black;
                    }
                }
            }
        }
        let mut frame = gif::Frame {
            width: width as u16,
            height: height as u16,
            delay: job.delay,
            buffer: Cow::Owned(indices),
            ..gif::Frame::default()
        };
        frame.make_lzw_pre_encoded();
        frame
    }
}

#[cfg(test)]
mod tests {
    use super::*;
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

    fn short(max_steps: u32, frame_skip: u32) -> ReplayOptions {
        ReplayOptions {
            frame_skip,
            max_steps: Some(max_steps),
            ..ReplayOptions::default()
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
        let replay =
            record_episode(&policy(), WalkerConfig::normal(), 4, &short(20, 2)).expect("record");
        assert_eq!(replay.length, 20);
        assert_eq!(replay.outcome, None);
        assert_eq!(replay.outcome_label(), "stopped at max steps");
        let gif = decode(&replay.to_gif().expect("encode"));
        assert_eq!((gif.width, gif.height), (600, 400));
        // Steps 0, 2, ..., 20.
        assert_eq!(gif.delays.len(), 11);
        assert_eq!(replay.frame_count(), 11);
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
        let replay =
            record_episode(&policy(), WalkerConfig::hardcore(), 2, &short(0, 2)).expect("record");
        let gif = decode(&replay.to_gif().expect("encode"));
        let mut env = BipedalWalker::new(WalkerConfig::hardcore());
        env.reset(2);
        let want = render::render(&env.scene_view(0));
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
        let threaded = ReplayOptions {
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
        let stochastic = ReplayOptions {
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
        let replay = record_episode(
            &bundle,
            WalkerConfig::normal(),
            0,
            &ReplayOptions {
                frame_skip: 10,
                ..ReplayOptions::default()
            },
        )
        .expect("record");
        let mut env = crate::walker_env::WalkerVecEnv::new(WalkerConfig::normal(), 1);
        let eval = crate::trainer::evaluate(&bundle, &mut env, 1, 0).expect("evaluate");
        assert_eq!(eval[0].episodic_length, u64::from(replay.length));
        assert_eq!(eval[0].episodic_return, replay.episode_return);
        assert_eq!(replay.outcome, Some(Outcome::Fell));
    }

    #[test]
    fn bad_options_and_paths_are_errors() {
        let err =
            record_episode(&policy(), WalkerConfig::normal(), 0, &short(4, 0)).expect_err("skip 0");
        assert!(err.to_string().contains("frame_skip"), "{err}");
        let replay =
            record_episode(&policy(), WalkerConfig::normal(), 0, &short(2, 1)).expect("rec");
        let bad = std::env::temp_dir()
            .join("stride-no-such-dir")
            .join("x.gif");
        let err = write_gif(&replay, &bad).expect_err("missing directory");
        assert!(err.to_string().contains("stride-no-such-dir"), "{err}");
    }
}
