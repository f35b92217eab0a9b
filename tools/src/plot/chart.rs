//! A small chart renderer on tiny-skia: a [`Figure`] of one or more stacked panels sharing the
//! x axis (env steps), each with lines, points, shaded bands and labelled horizontal lines,
//! plus a title, 1-2-5 ticks with labels, axis labels and a legend column on the right.
//!
//! Text is stride-common's 8 × 8 bitmap font, so labels are ASCII.

use crate::text::{draw_text, draw_text_up, text_height, text_width};
use tiny_skia::{
    Color, FillRule, LineCap, LineJoin, Mask, Paint, Path, PathBuilder, Pixmap, Rect, Stroke,
    StrokeDash, Transform,
};

/// Something drawn in a panel, in data coordinates.
#[allow(missing_docs)] // The fields are what their names say.
pub enum Layer {
    /// A polyline through the points.
    Line {
        x: Vec<f64>,
        y: Vec<f64>,
        color: Color,
        width: f32,
    },
    /// A dot at every point.
    Points {
        x: Vec<f64>,
        y: Vec<f64>,
        color: Color,
        radius: f32,
    },
    /// The area between `lo` and `hi` over `x`.
    Band {
        x: Vec<f64>,
        lo: Vec<f64>,
        hi: Vec<f64>,
        color: Color,
    },
}

/// A dashed horizontal reference line with a label at its right end.
pub struct HLine {
    /// Its height, in data coordinates.
    pub y: f64,
    /// Its colour.
    pub color: Color,
    /// Its label.
    pub label: String,
}

/// One plot area with its own y axis.
pub struct Panel {
    /// The y axis's label.
    pub y_label: String,
    /// What is drawn, in order.
    pub layers: Vec<Layer>,
    /// Reference lines.
    pub hlines: Vec<HLine>,
}

/// How a legend entry is drawn.
pub enum Mark {
    /// A short line of this colour and width.
    #[allow(missing_docs)]
    Line { color: Color, width: f32 },
    /// A dot.
    Point(Color),
    /// A filled square.
    Patch(Color),
}

/// A whole image.
pub struct Figure {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The title, at the top.
    pub title: String,
    /// A smaller line under the title.
    pub subtitle: String,
    /// The shared x axis's label.
    pub x_label: String,
    /// The panels, top to bottom.
    pub panels: Vec<Panel>,
    /// Legend entries, right of the panels.
    pub legend: Vec<(String, Mark)>,
}

/// An 8-bit RGB colour (tiny-skia's `Color` cannot be built in a `const`).
pub type Rgb = [u8; 3];

const TEXT: Rgb = [30, 30, 30];
const AXIS: Rgb = [90, 90, 90];
const GRID: Rgb = [228, 228, 228];
const TOP: f32 = 48.0;
const BOTTOM: f32 = 46.0;
const PANEL_GAP: f32 = 22.0;
const LEGEND_ROW: i32 = 18;

/// The opaque colour `c`.
pub fn rgb(c: Rgb) -> Color {
    Color::from_rgba8(c[0], c[1], c[2], 255)
}

/// `color` with alpha `a` (0-1).
pub fn alpha(mut color: Color, a: f32) -> Color {
    color.set_alpha(a);
    color
}

/// A step of the form {1, 2, 5} · 10^k near `span / target` (Heckbert's rounding), which
/// gives between 0.6 and 1.5 times `target` intervals over `span` (1 for an empty or
/// non-finite span).
pub(super) fn nice_step(span: f64, target: usize) -> f64 {
    let raw = span / target.max(1) as f64;
    if !raw.is_finite() || raw <= 0.0 {
        return 1.0;
    }
    let magnitude = 10f64.powf(raw.log10().floor());
    let norm = raw / magnitude;
    let nice = if norm < 1.5 {
        1.0
    } else if norm < 3.0 {
        2.0
    } else if norm < 7.0 {
        5.0
    } else {
        10.0
    };
    nice * magnitude
}

/// The multiples of `step` within [`lo`, `hi`].
pub(super) fn ticks(lo: f64, hi: f64, step: f64) -> Vec<f64> {
    let first = (lo / step - 1e-9).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    // `+ 0.0` turns −0 into 0 so that no tick is labelled "-0".
    (first..=last).map(|k| k as f64 * step + 0.0).collect()
}

/// Env steps with a k/M/G suffix: 0, 500k, 1M, 1.5M, 2.25M.
pub(super) fn format_steps(v: f64) -> String {
    let a = v.abs();
    let (scaled, suffix) = if a >= 1e9 {
        (v / 1e9, "G")
    } else if a >= 1e6 {
        (v / 1e6, "M")
    } else if a >= 1e3 {
        (v / 1e3, "k")
    } else {
        (v, "")
    };
    let mut s = format!("{scaled:.3}");
    if s.contains('.') {
        s = s.trim_end_matches('0').trim_end_matches('.').to_string();
    }
    if s == "-0" {
        s = "0".to_string();
    }
    format!("{s}{suffix}")
}

/// A tick value with as many decimals as the tick step needs.
pub(super) fn format_value(v: f64, step: f64) -> String {
    if v == 0.0 {
        "0".to_string()
    } else if step >= 1000.0 {
        format_steps(v)
    } else if step < 1e-4 {
        format!("{v:.1e}")
    } else {
        let decimals = (-step.log10() - 1e-9).ceil().max(0.0) as usize;
        format!("{v:.decimals$}")
    }
}

/// Minimum and maximum of the finite values, `None` if there are none.
fn extent<'a>(values: impl IntoIterator<Item = &'a f64>) -> Option<(f64, f64)> {
    values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold(None, |acc, &v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

impl Layer {
    fn xs(&self) -> &[f64] {
        match self {
            Layer::Line { x, .. } | Layer::Points { x, .. } | Layer::Band { x, .. } => x,
        }
    }

    fn ys(&self) -> Vec<&f64> {
        match self {
            Layer::Line { y, .. } | Layer::Points { y, .. } => y.iter().collect(),
            Layer::Band { lo, hi, .. } => lo.iter().chain(hi).collect(),
        }
    }
}

/// A y axis: the range, its ticks and their labels.
struct YAxis {
    lo: f64,
    hi: f64,
    ticks: Vec<(f64, String)>,
}

impl YAxis {
    fn for_panel(panel: &Panel) -> Option<Self> {
        let mut ys: Vec<&f64> = panel.layers.iter().flat_map(Layer::ys).collect();
        if ys.is_empty() {
            return None;
        }
        ys.extend(panel.hlines.iter().map(|h| &h.y));
        let (lo, hi) = extent(ys)?;
        let (lo, hi) = if hi - lo <= 1e-12 * lo.abs().max(1.0) {
            let pad = lo.abs().max(1.0) * 0.1;
            (lo - pad, hi + pad)
        } else {
            let pad = (hi - lo) * 0.04;
            (lo - pad, hi + pad)
        };
        // Ticks inside the padded data range (not widened to the next tick, which can waste
        // a fifth of the height).
        let step = nice_step(hi - lo, 6);
        let ticks = ticks(lo, hi, step)
            .into_iter()
            .map(|v| (v, format_value(v, step)))
            .collect();
        Some(Self { lo, hi, ticks })
    }

    fn label_width(&self) -> u32 {
        self.ticks
            .iter()
            .map(|(_, s)| text_width(s, 1))
            .max()
            .unwrap_or(0)
    }
}

/// Pixel rectangle of a panel's plot area and the data ranges mapped onto it.
struct Frame {
    left: f32,
    top: f32,
    right: f32,
    bottom: f32,
    x: (f64, f64),
    y: (f64, f64),
}

impl Frame {
    fn px(&self, x: f64) -> f32 {
        let t = (x - self.x.0) / (self.x.1 - self.x.0);
        self.left + (t as f32) * (self.right - self.left)
    }

    fn py(&self, y: f64) -> f32 {
        let t = (y - self.y.0) / (self.y.1 - self.y.0);
        self.bottom - (t as f32) * (self.bottom - self.top)
    }

    fn rect(&self) -> Option<Rect> {
        Rect::from_ltrb(self.left, self.top, self.right, self.bottom)
    }
}

fn paint(color: Color) -> Paint<'static> {
    let mut paint = Paint::default();
    paint.set_color(color);
    paint.anti_alias = true;
    paint
}

fn stroke(width: f32, dashed: bool) -> Stroke {
    Stroke {
        width,
        line_cap: LineCap::Round,
        line_join: LineJoin::Round,
        dash: if dashed {
            StrokeDash::new(vec![8.0, 5.0], 0.0)
        } else {
            None
        },
        ..Stroke::default()
    }
}

fn segment(x0: f32, y0: f32, x1: f32, y1: f32) -> Option<Path> {
    let mut pb = PathBuilder::new();
    pb.move_to(x0, y0);
    pb.line_to(x1, y1);
    pb.finish()
}

fn polyline(points: impl IntoIterator<Item = (f32, f32)>) -> Option<Path> {
    let mut pb = PathBuilder::new();
    for (i, (x, y)) in points.into_iter().enumerate() {
        if i == 0 {
            pb.move_to(x, y);
        } else {
            pb.line_to(x, y);
        }
    }
    pb.finish()
}

fn line(pixmap: &mut Pixmap, path: Option<Path>, color: Color, width: f32, dashed: bool) {
    if let Some(path) = path {
        let s = stroke(width, dashed);
        pixmap.stroke_path(&path, &paint(color), &s, Transform::identity(), None);
    }
}

/// Text centred on `cx`.
fn text_centred(pixmap: &mut Pixmap, cx: f32, y: i32, text: &str, scale: u32) {
    let x = cx as i32 - (text_width(text, scale) / 2) as i32;
    draw_text(pixmap, x, y, text, scale, rgb(TEXT));
}

/// Draws the figure; `None` if its size is zero or the layout leaves no room to plot.
pub fn render(fig: &Figure) -> Option<Pixmap> {
    let mut pixmap = Pixmap::new(fig.width, fig.height)?;
    pixmap.fill(Color::WHITE);
    let (w, h) = (fig.width as f32, fig.height as f32);

    let legend_w = fig
        .legend
        .iter()
        .map(|(label, _)| text_width(label, 1))
        .max()
        .map_or(0.0, |m| m as f32 + 48.0);
    let right = w - legend_w - 16.0;
    let axes: Vec<Option<YAxis>> = fig.panels.iter().map(YAxis::for_panel).collect();
    let label_w = axes.iter().flatten().map(YAxis::label_width).max();
    let left = 34.0 + label_w.unwrap_or(8) as f32;
    let n = fig.panels.len().max(1) as f32;
    let panel_h = (h - TOP - BOTTOM - PANEL_GAP * (n - 1.0)) / n;
    if right - left < 20.0 || panel_h < 20.0 {
        return None;
    }

    let x_extent = extent(
        fig.panels
            .iter()
            .flat_map(|p| p.layers.iter().flat_map(|l| l.xs())),
    );
    let (x_lo, x_hi) = match x_extent {
        Some((lo, hi)) if hi > lo => (if lo >= 0.0 { 0.0 } else { lo }, hi),
        Some((lo, _)) => (lo.min(0.0), lo.max(0.0) + 1.0),
        None => (0.0, 1.0),
    };
    let x_step = nice_step(x_hi - x_lo, 8);
    let x_ticks = ticks(x_lo, x_hi, x_step);

    // Title and subtitle, centred over the plot area (or shrunk to fit the image).
    let centre = (left + right) / 2.0;
    let title_scale = if text_width(&fig.title, 2) as f32 <= w - 20.0 {
        2
    } else {
        1
    };
    let tw = text_width(&fig.title, title_scale) as f32;
    let tx = (centre - tw / 2.0).clamp(6.0, (w - tw - 6.0).max(6.0));
    draw_text(
        &mut pixmap,
        tx as i32,
        8,
        &fig.title,
        title_scale,
        rgb(TEXT),
    );
    let sw = text_width(&fig.subtitle, 1) as f32;
    let sx = (centre - sw / 2.0).clamp(6.0, (w - sw - 6.0).max(6.0));
    draw_text(&mut pixmap, sx as i32, 30, &fig.subtitle, 1, rgb(AXIS));

    for (i, (panel, axis)) in fig.panels.iter().zip(&axes).enumerate() {
        let top = TOP + i as f32 * (panel_h + PANEL_GAP);
        let frame = Frame {
            left,
            top,
            right,
            bottom: top + panel_h,
            x: (x_lo, x_hi),
            y: axis.as_ref().map_or((0.0, 1.0), |a| (a.lo, a.hi)),
        };
        let last = i + 1 == fig.panels.len();
        draw_panel(
            &mut pixmap,
            panel,
            axis.as_ref(),
            &frame,
            &x_ticks,
            x_step,
            last,
        );
    }
    text_centred(
        &mut pixmap,
        centre,
        (h - BOTTOM + 26.0) as i32,
        &fig.x_label,
        1,
    );
    draw_legend(&mut pixmap, &fig.legend, right + 16.0, TOP);
    Some(pixmap)
}

fn draw_panel(
    pixmap: &mut Pixmap,
    panel: &Panel,
    axis: Option<&YAxis>,
    frame: &Frame,
    x_ticks: &[f64],
    x_step: f64,
    x_labels: bool,
) {
    let Some(rect) = frame.rect() else { return };
    // Grid and tick labels.
    for &x in x_ticks {
        let px = frame.px(x).round() + 0.5;
        line(
            pixmap,
            segment(px, frame.top, px, frame.bottom),
            rgb(GRID),
            1.0,
            false,
        );
        line(
            pixmap,
            segment(px, frame.bottom, px, frame.bottom + 4.0),
            rgb(AXIS),
            1.0,
            false,
        );
        if x_labels {
            let label = if x_step >= 1.0 {
                format_steps(x)
            } else {
                format_value(x, x_step)
            };
            text_centred(pixmap, px, frame.bottom as i32 + 8, &label, 1);
        }
    }
    if let Some(axis) = axis {
        for (y, label) in &axis.ticks {
            let py = frame.py(*y).round() + 0.5;
            line(
                pixmap,
                segment(frame.left, py, frame.right, py),
                rgb(GRID),
                1.0,
                false,
            );
            line(
                pixmap,
                segment(frame.left - 4.0, py, frame.left, py),
                rgb(AXIS),
                1.0,
                false,
            );
            let x = frame.left as i32 - 7 - text_width(label, 1) as i32;
            draw_text(pixmap, x, py as i32 - 4, label, 1, rgb(TEXT));
        }
    }
    let label_h = text_width(&panel.y_label, 1) as f32;
    let label_y = (frame.top + frame.bottom - label_h) / 2.0;
    draw_text_up(pixmap, 8, label_y as i32, &panel.y_label, 1, rgb(TEXT));

    // Data, clipped to the plot area.
    let mut clip = Mask::new(pixmap.width(), pixmap.height());
    if let Some(mask) = clip.as_mut() {
        let area = PathBuilder::from_rect(rect);
        mask.fill_path(&area, FillRule::Winding, false, Transform::identity());
    }
    let clip = clip.as_ref();
    for layer in &panel.layers {
        draw_layer(pixmap, layer, frame, clip);
    }
    for hline in &panel.hlines {
        let py = frame.py(hline.y);
        let path = segment(frame.left, py, frame.right, py);
        if let Some(path) = path {
            let s = stroke(1.5, true);
            pixmap.stroke_path(&path, &paint(hline.color), &s, Transform::identity(), clip);
        }
        let lw = text_width(&hline.label, 1) as f32;
        let above = py - 12.0;
        let ly = if above >= frame.top + 2.0 {
            above
        } else {
            py + 5.0
        };
        draw_text(
            pixmap,
            (frame.right - lw - 6.0) as i32,
            ly as i32,
            &hline.label,
            1,
            hline.color,
        );
    }
    if axis.is_none() {
        let cy = (frame.top + frame.bottom) / 2.0 - 4.0;
        text_centred(
            pixmap,
            (frame.left + frame.right) / 2.0,
            cy as i32,
            "no data",
            1,
        );
    }
    let mut border = PathBuilder::new();
    border.push_rect(rect);
    line(pixmap, border.finish(), rgb(AXIS), 1.0, false);
}

fn draw_layer(pixmap: &mut Pixmap, layer: &Layer, frame: &Frame, clip: Option<&Mask>) {
    let id = Transform::identity();
    match layer {
        Layer::Line { x, y, color, width } => {
            if x.len() == 1 {
                let mut pb = PathBuilder::new();
                pb.push_circle(frame.px(x[0]), frame.py(y[0]), width.max(1.5));
                if let Some(path) = pb.finish() {
                    pixmap.fill_path(&path, &paint(*color), FillRule::Winding, id, clip);
                }
            } else if let Some(path) =
                polyline(x.iter().zip(y).map(|(&x, &y)| (frame.px(x), frame.py(y))))
            {
                let s = stroke(*width, false);
                pixmap.stroke_path(&path, &paint(*color), &s, id, clip);
            }
        }
        Layer::Points {
            x,
            y,
            color,
            radius,
        } => {
            let mut pb = PathBuilder::new();
            for (&x, &y) in x.iter().zip(y) {
                pb.push_circle(frame.px(x), frame.py(y), *radius);
            }
            if let Some(path) = pb.finish() {
                pixmap.fill_path(&path, &paint(*color), FillRule::Winding, id, clip);
            }
        }
        Layer::Band { x, lo, hi, color } => {
            let upper = x.iter().zip(hi).map(|(&x, &y)| (frame.px(x), frame.py(y)));
            let lower = x
                .iter()
                .zip(lo)
                .rev()
                .map(|(&x, &y)| (frame.px(x), frame.py(y)));
            let mut pb = PathBuilder::new();
            for (i, (px, py)) in upper.chain(lower).enumerate() {
                if i == 0 {
                    pb.move_to(px, py);
                } else {
                    pb.line_to(px, py);
                }
            }
            pb.close();
            if let Some(path) = pb.finish() {
                pixmap.fill_path(&path, &paint(*color), FillRule::Winding, id, clip);
            }
        }
    }
}

fn draw_legend(pixmap: &mut Pixmap, entries: &[(String, Mark)], x: f32, y: f32) {
    if entries.is_empty() {
        return;
    }
    let width = entries
        .iter()
        .map(|(l, _)| text_width(l, 1))
        .max()
        .unwrap_or(0) as f32
        + 44.0;
    let height = (entries.len() as i32 * LEGEND_ROW + 8) as f32;
    if let Some(rect) = Rect::from_xywh(x.round() + 0.5, y.round() + 0.5, width, height) {
        let mut pb = PathBuilder::new();
        pb.push_rect(rect);
        line(pixmap, pb.finish(), rgb(GRID), 1.0, false);
    }
    let id = Transform::identity();
    for (i, (label, mark)) in entries.iter().enumerate() {
        let row = y as i32 + 4 + i as i32 * LEGEND_ROW;
        let cy = row as f32 + LEGEND_ROW as f32 / 2.0;
        let (x0, x1) = (x + 8.0, x + 32.0);
        match mark {
            Mark::Line { color, width } => {
                line(pixmap, segment(x0, cy, x1, cy), *color, *width, false)
            }
            Mark::Point(color) => {
                let mut pb = PathBuilder::new();
                pb.push_circle((x0 + x1) / 2.0, cy, 2.5);
                if let Some(path) = pb.finish() {
                    pixmap.fill_path(&path, &paint(*color), FillRule::Winding, id, None);
                }
            }
            Mark::Patch(color) => {
                if let Some(rect) = Rect::from_ltrb(x0, cy - 5.0, x1, cy + 5.0) {
                    pixmap.fill_rect(rect, &paint(*color), id, None);
                }
            }
        }
        let ty = cy as i32 - text_height(1) as i32 / 2;
        draw_text(pixmap, x1 as i32 + 8, ty, label, 1, rgb(TEXT));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_steps_are_one_two_five_times_a_power_of_ten() {
        assert_eq!(nice_step(10.0, 5), 2.0);
        assert_eq!(nice_step(5_000_000.0, 6), 1_000_000.0);
        assert_eq!(nice_step(1_000_000.0, 6), 200_000.0);
        assert_eq!(nice_step(420.0, 5), 100.0);
        assert!((nice_step(0.03, 5) - 0.005).abs() < 1e-15);
        assert!((nice_step(0.0123, 5) - 0.002).abs() < 1e-15);
        assert_eq!(nice_step(3.3, 6), 0.5);
        assert_eq!(nice_step(0.0, 5), 1.0);
        assert_eq!(nice_step(f64::NAN, 5), 1.0);
        for span in [0.7, 3.3, 17.0, 999.0, 2.5e6, 1e-3] {
            let step = nice_step(span, 5);
            let mantissa = step / 10f64.powf(step.log10().floor());
            assert!(
                [1.0, 2.0, 5.0].iter().any(|m| (mantissa - m).abs() < 1e-9),
                "{span}: {step}"
            );
            let intervals = span / step;
            assert!(
                (3.0 - 1e-9..=7.5 + 1e-9).contains(&intervals),
                "{span}: {step}"
            );
        }
    }

    #[test]
    fn ticks_are_the_step_multiples_inside_the_range() {
        assert_eq!(
            ticks(-120.0, 320.0, 100.0),
            vec![-100.0, 0.0, 100.0, 200.0, 300.0]
        );
        assert_eq!(ticks(0.0, 1.0, 0.25), vec![0.0, 0.25, 0.5, 0.75, 1.0]);
        let t = ticks(-0.05, 0.0, 0.05);
        assert_eq!(t.len(), 2);
        assert!(t[1].is_sign_positive());
    }

    #[test]
    fn steps_and_values_are_formatted_compactly() {
        assert_eq!(format_steps(0.0), "0");
        assert_eq!(format_steps(500_000.0), "500k");
        assert_eq!(format_steps(1_000_000.0), "1M");
        assert_eq!(format_steps(1_500_000.0), "1.5M");
        assert_eq!(format_steps(2_250_000.0), "2.25M");
        assert_eq!(format_steps(3e9), "3G");
        assert_eq!(format_steps(750.0), "750");
        assert_eq!(format_value(0.3000000000000004, 0.1), "0.3");
        assert_eq!(format_value(0.005, 0.001), "0.005");
        assert_eq!(format_value(-100.0, 50.0), "-100");
        assert_eq!(format_value(0.0, 0.1), "0");
        assert_eq!(format_value(2000.0, 1000.0), "2k");
        assert_eq!(format_value(2e-5, 1e-5), "2.0e-5");
    }

    #[test]
    fn a_figure_draws_its_data_inside_the_frame() {
        let red = rgb([255, 0, 0]);
        let fig = Figure {
            width: 400,
            height: 300,
            title: "t".into(),
            subtitle: String::new(),
            x_label: "env steps".into(),
            panels: vec![Panel {
                y_label: "y".into(),
                layers: vec![Layer::Line {
                    x: vec![0.0, 1000.0],
                    y: vec![0.0, 1.0],
                    color: red,
                    width: 3.0,
                }],
                hlines: vec![],
            }],
            legend: vec![],
        };
        let pixmap = render(&fig).expect("renders");
        let reddish = |p: &tiny_skia::PremultipliedColorU8| p.red() > 200 && p.green() < 80;
        let w = pixmap.width() as usize;
        let red_px: Vec<(usize, usize)> = pixmap
            .pixels()
            .iter()
            .enumerate()
            .filter(|(_, p)| reddish(p))
            .map(|(i, _)| (i % w, i / w))
            .collect();
        assert!(red_px.len() > 200, "{}", red_px.len());
        // The line rises left to right: its leftmost pixels sit lower than its rightmost.
        let (lx, ly) = *red_px.iter().min_by_key(|p| p.0).expect("some");
        let (rx, ry) = *red_px.iter().max_by_key(|p| p.0).expect("some");
        assert!(lx < rx && ly > ry, "({lx},{ly}) ({rx},{ry})");
        let too_small = Figure {
            width: 30,
            height: 30,
            ..fig
        };
        assert!(render(&too_small).is_none());
    }
}
