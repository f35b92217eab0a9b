//! Frame rendering: draws a [`SceneView`] (plain world-space data the env fills in) into a
//! 600 × 400 RGB [`Frame`] the way Gymnasium's BipedalWalker `render()` does (docs/env-fidelity.md §1, "Rendering").
//!
//! The renderer knows nothing about the physics or the env: the env copies its terrain, obstacle
//! boxes, clouds, body polygons and the lidar ray of the frame into a [`SceneView`], and
//! [`render`] turns that into pixels with tiny-skia. Only this module talks to tiny-skia.
//!
//! Coordinates follow Gymnasium: a surface pixel is metres · [`SCALE`], y up, and the frame is
//! the surface flipped vertically, cropped to the 600 columns starting at
//! `trunc(max(0, scroll) · 30)` (what `rgb_array`'s `[:, -600:]` keeps of the wider surface).
//! pygame puts pixel centres on integer coordinates, so a surface point (sx, sy) lands at
//! tiny-skia point (sx − offset + 0.5, 399.5 − sy); integer-coordinate lines then stay crisp.

use std::error::Error as StdError;
use std::path::{Path, PathBuf};

use tiny_skia::{FillRule, IntSize, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

/// Frame width in pixels (VIEWPORT_W).
pub const VIEWPORT_W: u32 = 600;
/// Frame height in pixels (VIEWPORT_H).
pub const VIEWPORT_H: u32 = 400;
/// Pixels per metre.
pub const SCALE: f32 = 30.0;
/// World width of the view in metres (VIEWPORT_W / SCALE = 20 m).
pub const VIEW_W_M: f32 = VIEWPORT_W as f32 / SCALE;

/// An RGB colour, 8 bits per channel.
pub type Rgb = [u8; 3];

/// Sky rectangle colour.
pub const SKY: Rgb = [215, 215, 255];
/// Cloud fill and outline colour.
pub const CLOUD: Rgb = [255, 255, 255];
/// Fill of the quad under each terrain edge, down to y = 0.
pub const GROUND: Rgb = [102, 153, 76];
/// Colour of terrain edge i for even i.
pub const TERRAIN_EDGE_EVEN: Rgb = [76, 255, 76];
/// Colour of terrain edge i for odd i.
pub const TERRAIN_EDGE_ODD: Rgb = [76, 204, 76];
/// Fill of static obstacle boxes (stumps, stairs, pit walls).
pub const OBSTACLE_FILL: Rgb = [255, 255, 255];
/// Outline of static obstacle boxes.
pub const OBSTACLE_OUTLINE: Rgb = [153, 153, 153];
/// Colour of the lidar ray.
pub const LIDAR: Rgb = [255, 0, 0];
/// Hull fill (colour1).
pub const HULL_FILL: Rgb = [127, 51, 229];
/// Hull outline (colour2).
pub const HULL_OUTLINE: Rgb = [76, 76, 127];
/// Fill of the i = −1 leg (legs[0] upper, legs[1] lower): (153, 76, 127) − 25·i.
pub const LEG_MINUS_FILL: Rgb = [178, 101, 152];
/// Outline of the i = −1 leg (legs[0], legs[1]): (102, 51, 76) − 25·i.
pub const LEG_MINUS_OUTLINE: Rgb = [127, 76, 101];
/// Fill of the i = +1 leg (legs[2] upper, legs[3] lower).
pub const LEG_PLUS_FILL: Rgb = [128, 51, 102];
/// Outline of the i = +1 leg (legs[2], legs[3]).
pub const LEG_PLUS_OUTLINE: Rgb = [77, 26, 51];
/// Start flag fill.
pub const FLAG_FILL: Rgb = [230, 51, 0];
/// Start flag pole and outline colour.
pub const FLAG_OUTLINE: Rgb = [0, 0, 0];
/// Colour of the surface where nothing is drawn (a fresh pygame surface is black).
pub const BACKGROUND: Rgb = [0, 0, 0];

/// Period of the env's `lidar_render` counter (it advances by one per rendered frame).
pub const LIDAR_RENDER_PERIOD: u32 = 100;

/// Start flag pole x in surface pixels: 3 · TERRAIN_STEP · SCALE = 42.
const FLAG_X_PX: f32 = 42.0;
/// Bottom of the flag pole in surface pixels: TERRAIN_HEIGHT · SCALE = 100.
const FLAG_Y1_PX: f32 = 100.0;
/// Top of the flag pole in surface pixels.
const FLAG_Y2_PX: f32 = FLAG_Y1_PX + 50.0;

/// Everything needed to draw one frame, in world metres (y up).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneView {
    /// Camera scroll, hull.x − 4.0 (spec §10). The view spans world x ∈ [max(0, scroll),
    /// max(0, scroll) + 20] and y ∈ [0, 13.333]. Cloud parallax and culling use it unclamped.
    pub scroll: f32,
    /// Terrain surface points (x_i, y_i), i = 0..199, in increasing x. Edge i joins points i
    /// and i + 1 and gets the quad under it filled down to y = 0.
    pub terrain: Vec<(f32, f32)>,
    /// Static obstacle polygons (stump, stair and pit-wall boxes) in world coordinates, in the
    /// order the terrain generator created them; they are drawn in reverse order, as
    /// Gymnasium's reversed terrain list does.
    pub obstacles: Vec<Vec<(f32, f32)>>,
    /// Cloud polygons (5 vertices each) in cloud coordinates before parallax (spec §4.4).
    /// Culling uses each polygon's own min / max x.
    pub clouds: Vec<Vec<(f32, f32)>>,
    /// Robot parts in draw order (legs[0..3] then the hull), world-space vertices.
    pub bodies: Vec<BodyView>,
    /// The one lidar ray to draw this frame, `(p1, p2)` with p2 the hit point or the ray's
    /// end; see [`lidar_ray_to_draw`] for which ray that is.
    pub lidar: Option<((f32, f32), (f32, f32))>,
}

/// One robot part: a convex polygon with its two colours.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyView {
    /// World-space vertices (metres, y up), in order around the polygon.
    pub polygon: Vec<(f32, f32)>,
    /// Fill colour (Gymnasium's colour1), also used for the anti-aliased edge.
    pub fill: Rgb,
    /// 1-px outline colour (Gymnasium's colour2).
    pub outline: Rgb,
}

/// A rendered frame: RGB8, row-major, top row first (the layout of `rgb_array`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    /// Width in pixels ([`VIEWPORT_W`]).
    pub width: u32,
    /// Height in pixels ([`VIEWPORT_H`]).
    pub height: u32,
    /// `width · height · 3` bytes, R, G, B per pixel.
    pub pixels: Vec<u8>,
}

/// What can go wrong turning a frame into a PNG file.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The PNG encoder rejected the image.
    #[error("PNG encoding failed")]
    Png(#[source] Box<dyn StdError + Send + Sync>),
    /// The frame's pixel buffer does not hold `width · height · 3` bytes.
    #[error("frame is {width}x{height} but holds {len} bytes")]
    BadSize {
        /// Claimed width.
        width: u32,
        /// Claimed height.
        height: u32,
        /// Actual length of `pixels`.
        len: usize,
    },
    /// Writing the PNG file failed.
    #[error("cannot write PNG to {}", path.display())]
    Io {
        /// The file that could not be written.
        path: PathBuf,
        /// The underlying I/O error.
        #[source]
        source: std::io::Error,
    },
}

impl Frame {
    /// The RGB colour at column `x`, row `y` (row 0 = top), or `None` outside the frame.
    pub fn pixel(&self, x: u32, y: u32) -> Option<Rgb> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        let p = self.pixels.get(i..i + 3)?;
        Some([p[0], p[1], p[2]])
    }

    /// Encodes the frame as an 8-bit PNG (RGBA, fully opaque).
    pub fn encode_png(&self) -> Result<Vec<u8>, RenderError> {
        let bad_size = || RenderError::BadSize {
            width: self.width,
            height: self.height,
            len: self.pixels.len(),
        };
        if self.pixels.len() != self.width as usize * self.height as usize * 3 {
            return Err(bad_size());
        }
        let rgba: Vec<u8> = self
            .pixels
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect();
        let size = IntSize::from_wh(self.width, self.height).ok_or_else(bad_size)?;
        let pixmap = Pixmap::from_vec(rgba, size).ok_or_else(bad_size)?;
        pixmap
            .encode_png()
            .map_err(|e| RenderError::Png(Box::new(e)))
    }

    /// Encodes the frame as PNG and writes it to `path`.
    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<(), RenderError> {
        let path = path.as_ref();
        let bytes = self.encode_png()?;
        std::fs::write(path, bytes).map_err(|source| RenderError::Io {
            path: path.to_path_buf(),
            source,
        })
    }
}

/// Which lidar ray Gymnasium draws for a given value of the env's `lidar_render` counter
/// (already advanced for this frame, in `0..LIDAR_RENDER_PERIOD`): rays 0..n−1 for counter
/// 0..n−1, then n−1..0 for counter n..2n−1, and none for the rest of the period.
pub fn lidar_ray_to_draw(lidar_render: u32, rays: usize) -> Option<usize> {
    let i = lidar_render as usize;
    if i < rays {
        Some(i)
    } else if i < 2 * rays {
        Some(2 * rays - 1 - i)
    } else {
        None
    }
}

/// Draws one frame of `scene` in Gymnasium's order: sky, clouds, ground fill, lidar, terrain
/// edges, obstacles, robot bodies, start flag.
pub fn render(scene: &SceneView) -> Frame {
    let mut canvas = Canvas::new(scene.scroll);
    let scroll = scene.scroll;

    // Gymnasium's sky covers surface x ∈ [scroll, scroll + 20] m, not the view: when the hull
    // is left of x = 4 m (scroll < 0) a strip at the right stays black. pygame fills whole
    // pixels, so the left edge is snapped instead of anti-aliased.
    let sky_left = (scroll * SCALE).trunc() - canvas.offset_px;
    canvas.fill_rect(sky_left, sky_left + VIEWPORT_W as f32 + 1.0, SKY);

    for cloud in &scene.clouds {
        let (x1, x2) = x_range(cloud);
        if x2 < scroll / 2.0 || x1 > scroll / 2.0 + VIEW_W_M {
            continue;
        }
        let parallax_px = scroll * SCALE / 2.0;
        let pts: Vec<(f32, f32)> = cloud
            .iter()
            .map(|&(x, y)| canvas.surface_to_px(x * SCALE + parallax_px, y * SCALE))
            .collect();
        canvas.polygon_aa(&pts, CLOUD);
    }

    for pair in scene.terrain.windows(2) {
        let ((xa, ya), (xb, yb)) = (pair[0], pair[1]);
        if xb < scroll || xa > scroll + VIEW_W_M {
            continue;
        }
        let quad =
            [(xa, ya), (xb, yb), (xb, 0.0), (xa, 0.0)].map(|(x, y)| canvas.world_to_px(x, y));
        canvas.polygon_aa(&quad, GROUND);
    }

    if let Some((p1, p2)) = scene.lidar {
        let line = [
            canvas.world_to_px(p1.0, p1.1),
            canvas.world_to_px(p2.0, p2.1),
        ];
        canvas.polyline(&line, LIDAR, false);
    }

    // Gymnasium reverses its terrain list: edges last-to-first, then obstacles last-to-first.
    let edges = scene.terrain.windows(2).enumerate().rev();
    for (i, pair) in edges {
        let colour = if i % 2 == 0 {
            TERRAIN_EDGE_EVEN
        } else {
            TERRAIN_EDGE_ODD
        };
        let line = [pair[0], pair[1]].map(|(x, y)| canvas.world_to_px(x, y));
        canvas.polyline(&line, colour, true);
    }
    for obstacle in scene.obstacles.iter().rev() {
        canvas.body(obstacle, OBSTACLE_FILL, OBSTACLE_OUTLINE);
    }
    for body in &scene.bodies {
        canvas.body(&body.polygon, body.fill, body.outline);
    }

    let pole =
        [(FLAG_X_PX, FLAG_Y1_PX), (FLAG_X_PX, FLAG_Y2_PX)].map(|(x, y)| canvas.surface_to_px(x, y));
    canvas.polyline(&pole, FLAG_OUTLINE, true);
    let flag = [
        (FLAG_X_PX, FLAG_Y2_PX),
        (FLAG_X_PX, FLAG_Y2_PX - 10.0),
        (FLAG_X_PX + 25.0, FLAG_Y2_PX - 5.0),
    ]
    .map(|(x, y)| canvas.surface_to_px(x, y));
    canvas.fill(&flag, FLAG_FILL, false);
    canvas.outline(&flag, FLAG_OUTLINE);

    canvas.into_frame()
}

/// Smallest and largest x of a polygon.
fn x_range(poly: &[(f32, f32)]) -> (f32, f32) {
    poly.iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &(x, _)| {
            (lo.min(x), hi.max(x))
        })
}

/// A tiny-skia pixmap plus the crop offset, with the few pygame primitives the scene needs.
struct Canvas {
    /// The frame being drawn, RGBA premultiplied (always opaque here).
    pixmap: Pixmap,
    /// Surface column that becomes frame column 0: `trunc(max(0, scroll) · SCALE)`.
    offset_px: f32,
}

impl Canvas {
    /// A black canvas cropped for `scroll`.
    fn new(scroll: f32) -> Self {
        // Cannot fail: both dimensions are non-zero constants far below tiny-skia's limits.
        let mut pixmap = Pixmap::new(VIEWPORT_W, VIEWPORT_H).expect("600x400 is a valid pixmap");
        let [r, g, b] = BACKGROUND;
        pixmap.fill(tiny_skia::Color::from_rgba8(r, g, b, 255));
        // The surface is int(600 + max(0, scroll)·30) wide and the frame its last 600 columns.
        let offset_px = (scroll.max(0.0) * SCALE).trunc();
        Self { pixmap, offset_px }
    }

    /// Frame coordinates (tiny-skia, pixel centres at +0.5) of surface pixel (sx, sy), y up.
    fn surface_to_px(&self, sx: f32, sy: f32) -> (f32, f32) {
        (sx - self.offset_px + 0.5, VIEWPORT_H as f32 - 0.5 - sy)
    }

    /// Frame coordinates of world point (x, y) in metres.
    fn world_to_px(&self, x: f32, y: f32) -> (f32, f32) {
        self.surface_to_px(x * SCALE, y * SCALE)
    }

    /// Fills whole columns `left..right` of every row, without anti-aliasing.
    fn fill_rect(&mut self, left: f32, right: f32, colour: Rgb) {
        let right = right.min(VIEWPORT_W as f32);
        let left = left.max(0.0);
        if let Some(rect) = Rect::from_ltrb(left, 0.0, right, VIEWPORT_H as f32) {
            let paint = paint(colour, false);
            self.pixmap
                .fill_rect(rect, &paint, Transform::identity(), None);
        }
    }

    /// Fills a polygon given in frame coordinates.
    fn fill(&mut self, pts: &[(f32, f32)], colour: Rgb, anti_alias: bool) {
        if let Some(path) = path(pts, true) {
            let paint = paint(colour, anti_alias);
            self.pixmap.fill_path(
                &path,
                &paint,
                FillRule::Winding,
                Transform::identity(),
                None,
            );
        }
    }

    /// Strokes a 1-px line through `pts` (anti-aliased like `aaline`, or crisp like
    /// `draw.line`).
    fn polyline(&mut self, pts: &[(f32, f32)], colour: Rgb, anti_alias: bool) {
        if let Some(path) = path(pts, false) {
            self.stroke(&path, colour, anti_alias);
        }
    }

    /// Strokes the closed crisp 1-px outline of a polygon (`draw.polygon(width=1)`).
    fn outline(&mut self, pts: &[(f32, f32)], colour: Rgb) {
        if let Some(path) = path(pts, true) {
            self.stroke(&path, colour, false);
        }
    }

    /// Strokes `path` 1 px wide.
    fn stroke(&mut self, path: &tiny_skia::Path, colour: Rgb, anti_alias: bool) {
        // Width 0 is tiny-skia's crisp hairline; width 1 with anti-aliasing is its AA hairline.
        let width = if anti_alias { 1.0 } else { 0.0 };
        let stroke = Stroke {
            width,
            ..Stroke::default()
        };
        let paint = paint(colour, anti_alias);
        self.pixmap
            .stroke_path(path, &paint, &stroke, Transform::identity(), None);
    }

    /// `draw.polygon` + `gfxdraw.aapolygon` in one colour: fill plus an anti-aliased edge,
    /// which also closes seams between neighbouring quads.
    fn polygon_aa(&mut self, pts: &[(f32, f32)], colour: Rgb) {
        self.fill(pts, colour, true);
        if let Some(path) = path(pts, true) {
            self.stroke(&path, colour, true);
        }
    }

    /// A Gymnasium drawlist polygon in world coordinates: fill and AA edge in `fill`, then a
    /// crisp 1-px outline in `outline`.
    fn body(&mut self, world: &[(f32, f32)], fill: Rgb, outline: Rgb) {
        let pts: Vec<(f32, f32)> = world.iter().map(|&(x, y)| self.world_to_px(x, y)).collect();
        self.polygon_aa(&pts, fill);
        self.outline(&pts, outline);
    }

    /// The finished RGB frame.
    fn into_frame(self) -> Frame {
        // Every pixel is opaque (the canvas starts opaque black), so premultiplied RGB is RGB.
        let pixels = self
            .pixmap
            .data()
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        Frame {
            width: VIEWPORT_W,
            height: VIEWPORT_H,
            pixels,
        }
    }
}

/// An opaque solid paint.
fn paint(colour: Rgb, anti_alias: bool) -> Paint<'static> {
    let mut paint = Paint::default();
    let [r, g, b] = colour;
    paint.set_color_rgba8(r, g, b, 255);
    paint.anti_alias = anti_alias;
    paint
}

/// A path through `pts`, closed if asked; `None` for fewer than two points or non-finite input.
fn path(pts: &[(f32, f32)], close: bool) -> Option<tiny_skia::Path> {
    let (&(x0, y0), rest) = pts.split_first()?;
    if rest.is_empty() {
        return None;
    }
    let mut pb = PathBuilder::with_capacity(pts.len() + 1, pts.len());
    pb.move_to(x0, y0);
    for &(x, y) in rest {
        pb.line_to(x, y);
    }
    if close {
        pb.close();
    }
    pb.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Gymnasium's TERRAIN_STEP and TERRAIN_HEIGHT, so the synthetic scene looks like a reset.
    const TS: f32 = 14.0 / 30.0;
    const TH: f32 = 400.0 / 30.0 / 4.0;

    /// 200 flat terrain points at TERRAIN_HEIGHT.
    fn flat_terrain() -> Vec<(f32, f32)> {
        (0..200).map(|i| (i as f32 * TS, TH)).collect()
    }

    /// The hull polygon (spec §2.1) placed at `(x, y)`, unrotated.
    fn hull_at(x: f32, y: f32) -> BodyView {
        let verts = [
            (-30.0, 9.0),
            (6.0, 9.0),
            (34.0, 1.0),
            (34.0, -8.0),
            (-30.0, -8.0),
        ];
        BodyView {
            polygon: verts
                .iter()
                .map(|&(px, py)| (x + px / SCALE, y + py / SCALE))
                .collect(),
            fill: HULL_FILL,
            outline: HULL_OUTLINE,
        }
    }

    /// A box of half-extents (hw, hh) centred at (x, y), rotated by `angle`.
    fn leg_box(x: f32, y: f32, hw: f32, hh: f32, angle: f32, fill: Rgb, outline: Rgb) -> BodyView {
        let (s, c) = angle.sin_cos();
        let polygon = [(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)]
            .iter()
            .map(|&(dx, dy)| (x + c * dx - s * dy, y + s * dx + c * dy))
            .collect();
        BodyView {
            polygon,
            fill,
            outline,
        }
    }

    /// A full scene resembling the reference frames: bumpy terrain, stumps, clouds, legs,
    /// hull and one lidar ray.
    fn demo_scene(scroll: f32) -> SceneView {
        let terrain = (0..200)
            .map(|i| {
                let x = i as f32 * TS;
                let y = if i <= 20 {
                    TH
                } else {
                    TH + 0.3 * (x * 0.7).sin()
                };
                (x, y)
            })
            .collect();
        let stump = |x: f32, c: f32| {
            vec![
                (x, TH),
                (x + c * TS, TH),
                (x + c * TS, TH + c * TS),
                (x, TH + c * TS),
            ]
        };
        let clouds = [(8.0_f32, 0.0_f32), (30.0, 1.0)]
            .iter()
            .map(|&(cx, jitter)| {
                (0..5)
                    .map(|a| {
                        let t = std::f32::consts::TAU * a as f32 / 5.0;
                        (
                            cx + 15.0 * TS * t.sin() + jitter,
                            10.0 + 5.0 * TS * t.cos() + 0.5 * jitter,
                        )
                    })
                    .collect()
            })
            .collect();
        let hx = scroll + 4.0;
        let hy = 5.6;
        let bodies = vec![
            leg_box(
                hx - 0.2,
                5.0,
                0.1333,
                0.5667,
                -0.4,
                LEG_MINUS_FILL,
                LEG_MINUS_OUTLINE,
            ),
            leg_box(
                hx - 0.6,
                4.0,
                0.1067,
                0.5667,
                0.6,
                LEG_MINUS_FILL,
                LEG_MINUS_OUTLINE,
            ),
            leg_box(
                hx + 0.2,
                5.0,
                0.1333,
                0.5667,
                0.4,
                LEG_PLUS_FILL,
                LEG_PLUS_OUTLINE,
            ),
            leg_box(
                hx + 0.4,
                3.9,
                0.1067,
                0.5667,
                -0.1,
                LEG_PLUS_FILL,
                LEG_PLUS_OUTLINE,
            ),
            hull_at(hx, hy),
        ];
        SceneView {
            scroll,
            terrain,
            obstacles: vec![stump(scroll + 9.0, 1.0), stump(scroll + 13.0, 2.0)],
            clouds,
            bodies,
            lidar: Some((
                (hx, hy),
                (hx + 5.333 * 0.3_f32.sin(), hy - 5.333 * 0.3_f32.cos()),
            )),
        }
    }

    /// A flat-terrain scene with nothing else in it.
    fn flat_scene(scroll: f32) -> SceneView {
        SceneView {
            scroll,
            terrain: flat_terrain(),
            ..SceneView::default()
        }
    }

    #[test]
    fn frame_is_600_by_400_rgb() {
        let frame = render(&demo_scene(3.0));
        assert_eq!((frame.width, frame.height), (600, 400));
        assert_eq!(frame.pixels.len(), 600 * 400 * 3);
        assert_eq!(frame.pixel(600, 0), None);
        assert!(frame.pixel(599, 399).is_some());
    }

    #[test]
    fn top_of_an_empty_sky_is_sky_coloured() {
        let frame = render(&flat_scene(5.0));
        for x in [0, 300, 599] {
            assert_eq!(frame.pixel(x, 0), Some(SKY), "column {x}");
        }
    }

    #[test]
    fn below_flat_terrain_is_ground_coloured() {
        let frame = render(&flat_scene(5.0));
        // TH = 3.333 m is surface row 100, i.e. frame row 299; rows 300.. are ground.
        for (x, y) in [(0, 399), (300, 350), (599, 305)] {
            assert_eq!(frame.pixel(x, y), Some(GROUND), "pixel ({x}, {y})");
        }
        assert_eq!(frame.pixel(300, 290), Some(SKY));
        let edge = frame.pixel(300, 299).map(|p| p[1]);
        assert!(edge >= Some(204), "terrain edge at row 299, got {edge:?}");
    }

    #[test]
    fn hull_centre_shows_hull_fill() {
        let scroll = 7.25;
        let mut scene = flat_scene(scroll);
        scene.bodies.push(hull_at(scroll + 4.0, 5.6));
        let frame = render(&scene);
        // World x = scroll + 4 is 4 m = 120 px right of the view's left edge (± the crop's
        // truncation); y = 5.6 m is surface row 168 = frame row 231.
        assert_eq!(frame.pixel(120, 231), Some(HULL_FILL));
        assert_eq!(frame.pixel(120, 200), Some(SKY));
        // The bottom outline at y = 5.6 − 8/30 m (surface row 160, frame row 239).
        assert_eq!(frame.pixel(110, 239), Some(HULL_OUTLINE));
    }

    /// First column in `row` that has colour `colour`.
    fn first_column(frame: &Frame, row: u32, colour: Rgb) -> Option<u32> {
        (0..frame.width).find(|&x| frame.pixel(x, row) == Some(colour))
    }

    #[test]
    fn scrolling_moves_terrain_by_scroll_times_scale() {
        // A 2 m high plateau starting at x = 14 m.
        let terrain: Vec<(f32, f32)> = (0..200)
            .map(|i| {
                let x = i as f32 * TS;
                (x, if x >= 14.0 { TH + 2.0 } else { TH })
            })
            .collect();
        let row = 250; // y = 149.5 px ≈ 5 m: above flat ground, inside the plateau
        let at = |scroll: f32| {
            let scene = SceneView {
                scroll,
                terrain: terrain.clone(),
                ..SceneView::default()
            };
            first_column(&render(&scene), row, GROUND)
        };
        let base = at(0.0).expect("plateau visible at scroll 0");
        assert!(
            (410..425).contains(&base),
            "plateau starts near 14 m · 30, got {base}"
        );
        assert_eq!(at(2.5), Some(base - 75));
        assert_eq!(at(4.0), Some(base - 120));
        // Negative scroll does not move the view (it is clamped at x = 0).
        assert_eq!(at(-0.5), Some(base));
    }

    #[test]
    fn clouds_move_at_half_speed() {
        let cloud = vec![(5.0, 11.0), (7.0, 11.0), (7.0, 12.0), (5.0, 12.0)];
        let at = |scroll: f32| {
            let scene = SceneView {
                scroll,
                terrain: flat_terrain(),
                clouds: vec![cloud.clone()],
                ..SceneView::default()
            };
            first_column(&render(&scene), 50, CLOUD)
        };
        assert_eq!(at(0.0), Some(150));
        // scroll 4 m: the view moves 120 px right, the cloud 60 px, so it appears 60 px left.
        assert_eq!(at(4.0), Some(90));
        // Culled once the cloud's right end is left of scroll / 2.
        assert_eq!(at(14.5), None);
    }

    #[test]
    fn negative_scroll_leaves_gymnasiums_black_strip() {
        let frame = render(&flat_scene(-1.0));
        assert_eq!(frame.pixel(599, 10), Some(BACKGROUND));
        assert_eq!(frame.pixel(560, 10), Some(SKY));
    }

    #[test]
    fn start_flag_and_lidar_are_drawn() {
        let mut scene = flat_scene(0.0);
        scene.lidar = Some(((10.0, 6.0), (10.0, TH)));
        let frame = render(&scene);
        // Flag triangle around surface (50, 145) = frame (50, 254); pole at column 42.
        assert_eq!(frame.pixel(50, 254), Some(FLAG_FILL));
        assert_eq!(frame.pixel(42, 270), Some(FLAG_OUTLINE));
        // Vertical ray at x = 10 m = column 300, between y = 6 m and the ground.
        assert_eq!(frame.pixel(300, 260), Some(LIDAR));
        assert_eq!(frame.pixel(300, 150), Some(SKY));
    }

    #[test]
    fn lidar_ray_sequence_matches_gymnasium() {
        let seq: Vec<Option<usize>> = (0..22).map(|c| lidar_ray_to_draw(c, 10)).collect();
        assert_eq!(seq[0], Some(0));
        assert_eq!(seq[9], Some(9));
        assert_eq!(seq[10], Some(9));
        assert_eq!(seq[19], Some(0));
        assert_eq!(seq[20], None);
        assert_eq!(lidar_ray_to_draw(99, 10), None);
    }

    #[test]
    fn png_has_signature_and_ihdr_size() {
        let frame = render(&demo_scene(2.0));
        let png = frame.encode_png().expect("encodes");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert_eq!(&png[12..16], b"IHDR");
        assert_eq!(
            u32::from_be_bytes([png[16], png[17], png[18], png[19]]),
            600
        );
        assert_eq!(
            u32::from_be_bytes([png[20], png[21], png[22], png[23]]),
            400
        );
        let decoded = Pixmap::decode_png(&png).expect("decodes");
        let p = decoded.pixel(120, 231).expect("in bounds");
        assert_eq!([p.red(), p.green(), p.blue()], HULL_FILL);
    }

    #[test]
    fn write_png_writes_a_decodable_file() {
        let path = std::env::temp_dir().join(format!("stride-render-{}.png", std::process::id()));
        render(&demo_scene(2.0)).write_png(&path).expect("writes");
        let bytes = std::fs::read(&path).expect("reads back");
        let _ = std::fs::remove_file(&path);
        let decoded = Pixmap::decode_png(&bytes).expect("decodes");
        assert_eq!((decoded.width(), decoded.height()), (600, 400));
        let bad = Frame {
            width: 2,
            height: 2,
            pixels: vec![0; 5],
        };
        assert!(matches!(
            bad.encode_png(),
            Err(RenderError::BadSize { len: 5, .. })
        ));
    }
}
