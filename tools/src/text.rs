//! Bitmap text on a tiny-skia [`Pixmap`]: font8x8's legacy 8 × 8 ASCII glyphs, scaled by an
//! integer factor, for labels on rendered frames and plots (tiny-skia draws no text itself).
//!
//! Text is blended source-over pixel by pixel (no anti-aliasing: a glyph pixel becomes a
//! `scale` × `scale` square), and whatever falls outside the pixmap is clipped. Characters
//! outside printable ASCII are drawn as `?`.

use font8x8::legacy::BASIC_LEGACY;
use tiny_skia::{Color, Pixmap, PremultipliedColorU8};

/// Width and height of one glyph cell in font pixels (before scaling).
pub const GLYPH_SIZE: u32 = 8;

/// Width in pixels of `text` drawn at `scale`: every character takes an 8 · `scale` cell.
pub fn text_width(text: &str, scale: u32) -> u32 {
    (text.chars().count() as u32)
        .saturating_mul(GLYPH_SIZE)
        .saturating_mul(scale)
}

/// Height in pixels of one line of text drawn at `scale` (8 · `scale`).
pub fn text_height(scale: u32) -> u32 {
    GLYPH_SIZE.saturating_mul(scale)
}

/// Draws `text` left to right with its top-left corner at (`x`, `y`), each font pixel as a
/// `scale` × `scale` square of `color`. Parts outside the pixmap are clipped; a scale of 0
/// draws nothing.
pub fn draw_text(pixmap: &mut Pixmap, x: i32, y: i32, text: &str, scale: u32, color: Color) {
    let cell = cell_size(scale);
    for (i, ch) in text.chars().enumerate() {
        let glyph = glyph(ch);
        let left = i64::from(x) + i as i64 * cell;
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..GLYPH_SIZE as usize {
                if bits & (1 << col) != 0 {
                    let px = left + col as i64 * i64::from(scale);
                    let py = i64::from(y) + row as i64 * i64::from(scale);
                    fill_square(pixmap, px, py, scale, color);
                }
            }
        }
    }
}

/// Draws `text` rotated a quarter turn anticlockwise, reading bottom to top (the usual y-axis
/// label): its bounding box, 8 · `scale` wide and [`text_width`] tall, has its top-left corner
/// at (`x`, `y`). Clipped like [`draw_text`].
pub fn draw_text_up(pixmap: &mut Pixmap, x: i32, y: i32, text: &str, scale: u32, color: Color) {
    let cell = cell_size(scale);
    let height = i64::from(text_width(text, scale));
    let s = i64::from(scale);
    for (i, ch) in text.chars().enumerate() {
        let glyph = glyph(ch);
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..GLYPH_SIZE as usize {
                if bits & (1 << col) != 0 {
                    // Distance along the text from its start (the bottom of the box), and the
                    // glyph row, which runs from the left edge (the letters' tops) rightwards.
                    let along = i as i64 * cell + col as i64 * s;
                    let px = i64::from(x) + row as i64 * s;
                    let py = i64::from(y) + height - along - s;
                    fill_square(pixmap, px, py, scale, color);
                }
            }
        }
    }
}

fn cell_size(scale: u32) -> i64 {
    i64::from(GLYPH_SIZE) * i64::from(scale)
}

/// The glyph of `ch`, `?` for anything outside printable ASCII (control characters included,
/// since their legacy glyphs are blank).
fn glyph(ch: char) -> [u8; 8] {
    let code = ch as u32;
    let index = if (0x20..0x7f).contains(&code) {
        code as usize
    } else {
        usize::from(b'?')
    };
    BASIC_LEGACY[index]
}

/// Blends a `size` × `size` square of `color` over the pixmap at (`x`, `y`), clipped to it.
fn fill_square(pixmap: &mut Pixmap, x: i64, y: i64, size: u32, color: Color) {
    let width = i64::from(pixmap.width());
    let height = i64::from(pixmap.height());
    let x0 = x.clamp(0, width);
    let x1 = (x + i64::from(size)).clamp(0, width);
    let y0 = y.clamp(0, height);
    let y1 = (y + i64::from(size)).clamp(0, height);
    let src = color.premultiply().to_color_u8();
    let pixels = pixmap.pixels_mut();
    for py in y0..y1 {
        let row = (py * width) as usize;
        for px in x0..x1 {
            let dst = &mut pixels[row + px as usize];
            *dst = blend(src, *dst);
        }
    }
}

/// Source-over blend of premultiplied colours.
fn blend(src: PremultipliedColorU8, dst: PremultipliedColorU8) -> PremultipliedColorU8 {
    if src.alpha() == 255 {
        return src;
    }
    let keep = 255 - u16::from(src.alpha());
    let mix = |s: u8, d: u8| -> u8 {
        // s + d·(255 − sa)/255, rounded; premultiplied inputs keep the result ≤ 255.
        (u16::from(s) + (u16::from(d) * keep + 127) / 255).min(255) as u8
    };
    let a = mix(src.alpha(), dst.alpha());
    let c = |s: u8, d: u8| mix(s, d).min(a);
    // Channels are clamped to alpha above, so from_rgba cannot refuse them.
    PremultipliedColorU8::from_rgba(
        c(src.red(), dst.red()),
        c(src.green(), dst.green()),
        c(src.blue(), dst.blue()),
        a,
    )
    .unwrap_or(dst)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lit(pixmap: &Pixmap) -> Vec<(u32, u32)> {
        let w = pixmap.width();
        pixmap
            .pixels()
            .iter()
            .enumerate()
            .filter(|(_, p)| p.alpha() != 0)
            .map(|(i, _)| (i as u32 % w, i as u32 / w))
            .collect()
    }

    #[test]
    fn drawing_a_sets_pixels_only_inside_its_scaled_cell() {
        for scale in [1, 3] {
            let mut pixmap = Pixmap::new(64, 64).expect("pixmap");
            draw_text(&mut pixmap, 10, 20, "A", scale, Color::BLACK);
            let on = lit(&pixmap);
            assert!(!on.is_empty(), "scale {scale}: nothing drawn");
            let size = 8 * scale;
            for &(x, y) in &on {
                assert!(
                    (10..10 + size).contains(&x),
                    "x {x} outside at scale {scale}"
                );
                assert!(
                    (20..20 + size).contains(&y),
                    "y {y} outside at scale {scale}"
                );
            }
            // 'A' has 28 lit font pixels (rows 0x0C 0x1E 0x33 0x33 0x3F 0x33 0x33 0x00).
            assert_eq!(on.len() as u32, 28 * scale * scale);
            // Its apex: row 0 is 0x0C, columns 2 and 3 (bit 0 is the leftmost column).
            assert_eq!(on.iter().filter(|p| p.1 == 20).count() as u32, 2 * scale);
            assert!(on.contains(&(10 + 2 * scale, 20)));
            assert!(!on.contains(&(10, 20)));
        }
    }

    #[test]
    fn width_is_eight_pixels_per_char_times_scale() {
        assert_eq!(text_width("", 3), 0);
        assert_eq!(text_width("A", 1), 8);
        assert_eq!(text_width("1.5M", 2), 64);
        // Counted in characters, not bytes.
        assert_eq!(text_width("±1", 1), 16);
        assert_eq!(text_height(2), 16);
    }

    #[test]
    fn text_is_clipped_at_every_edge() {
        let mut pixmap = Pixmap::new(16, 16).expect("pixmap");
        draw_text(&mut pixmap, -4, -4, "HH", 2, Color::BLACK);
        draw_text(&mut pixmap, 12, 12, "H", 2, Color::BLACK);
        draw_text(&mut pixmap, i32::MAX - 3, i32::MIN, "WW", 4, Color::BLACK);
        assert!(!lit(&pixmap).is_empty());
    }

    #[test]
    fn unknown_chars_are_drawn_as_question_marks() {
        let mut a = Pixmap::new(8, 8).expect("pixmap");
        let mut b = Pixmap::new(8, 8).expect("pixmap");
        draw_text(&mut a, 0, 0, "é", 1, Color::BLACK);
        draw_text(&mut b, 0, 0, "?", 1, Color::BLACK);
        assert_eq!(a.data(), b.data());
        assert!(!lit(&a).is_empty());
    }

    #[test]
    fn vertical_text_is_the_horizontal_text_turned_anticlockwise() {
        let mut flat = Pixmap::new(24, 8).expect("pixmap");
        let mut up = Pixmap::new(8, 24).expect("pixmap");
        draw_text(&mut flat, 0, 0, "Ab1", 1, Color::BLACK);
        draw_text_up(&mut up, 0, 0, "Ab1", 1, Color::BLACK);
        // Turning anticlockwise sends (x, y) to (y, width − 1 − x).
        let mut turned: Vec<(u32, u32)> = lit(&flat).iter().map(|&(x, y)| (y, 23 - x)).collect();
        let mut got = lit(&up);
        turned.sort_unstable();
        got.sort_unstable();
        assert_eq!(got, turned);
    }

    #[test]
    fn translucent_text_blends_over_the_background() {
        let mut pixmap = Pixmap::new(8, 8).expect("pixmap");
        pixmap.fill(Color::WHITE);
        let half_red = Color::from_rgba8(255, 0, 0, 128);
        draw_text(&mut pixmap, 0, 0, "A", 1, half_red);
        let p = pixmap.pixel(2, 0).expect("pixel");
        assert_eq!((p.red(), p.alpha()), (255, 255));
        assert!((120..=135).contains(&p.green()), "green {}", p.green());
        let untouched = pixmap.pixel(0, 0).expect("pixel");
        assert_eq!(untouched.green(), 255);
    }
}
