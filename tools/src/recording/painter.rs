//! Drawing a replay's frames: the scene, the text overlay, the fixed global palette and
//! each frame's LZW compression, done by the worker threads of [`super::record_episode`].

use std::borrow::Cow;

use crate::render::{self, Frame, SceneView};
use crate::text::{draw_text, text_height, text_width};
use tiny_skia::{Color, Pixmap};

/// Scale of the overlay's 8 × 8 glyphs.
const TEXT_SCALE: u32 = 2;

/// Distance of the overlay from the frame's top-left corner, in pixels.
const TEXT_MARGIN: u32 = 8;

/// A frame to draw: the scene, the overlay and how long it stays up.
pub(super) struct FrameJob {
    /// Position in the GIF.
    pub index: usize,
    /// What to draw.
    pub scene: SceneView,
    /// Overlay text, one entry per line.
    pub lines: Vec<String>,
    /// Display time in centiseconds.
    pub delay: u16,
}

/// Palette index that marks an unfilled lookup-table entry; the palette holds at most 255
/// colours so that it never names a real one.
const UNSET: u8 = 255;

/// The GIF's global palette: the renderer's scene colours, a 6 × 6 × 6 cube, then half-way
/// blends of pairs of scene colours (anti-aliased edges), up to 255 entries.
pub(super) fn palette() -> Vec<[u8; 3]> {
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
pub(super) struct Painter {
    palette: Vec<[u8; 3]>,
    /// Palette index of every 24-bit colour, [`UNSET`] until first seen.
    lut: Vec<u8>,
}

impl Painter {
    pub(super) fn new() -> Self {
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
    pub(super) fn frame(&mut self, job: &FrameJob) -> gif::Frame<'static> {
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

    #[test]
    fn the_palette_holds_every_scene_colour_exactly() {
        let p = palette();
        assert!(p.len() <= usize::from(UNSET), "{} entries", p.len());
        let mut painter = Painter::new();
        for c in [
            render::SKY,
            render::GROUND,
            render::HULL_FILL,
            render::LIDAR,
            [0, 0, 0],
        ] {
            let i = painter.index(c);
            assert_eq!(p[usize::from(i)], c);
        }
        // Anything else maps to its nearest entry, within the cube's half step of 25.5 per
        // channel (squared distance at most 3 · 25.5²).
        for c in [[158, 184, 165], [1, 2, 3], [250, 10, 128]] {
            let q = p[usize::from(painter.index(c))];
            let d: i32 = (0..3)
                .map(|k| (i32::from(q[k]) - i32::from(c[k])).pow(2))
                .sum();
            assert!(d <= 1951, "{c:?} -> {q:?}");
        }
    }
}
