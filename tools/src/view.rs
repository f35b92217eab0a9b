//! Turns a [`BipedalWalker`] into the renderer's plain [`SceneView`], with Gymnasium's camera
//! and colours.

use crate::render::{
    BodyView, HULL_FILL, HULL_OUTLINE, LEG_MINUS_FILL, LEG_MINUS_OUTLINE, LEG_PLUS_FILL,
    LEG_PLUS_OUTLINE, LIDAR_RENDER_PERIOD, SceneView, lidar_ray_to_draw,
};
use stride_common::env::BipedalWalker;

/// The camera keeps the hull this far from the left edge of the view, in metres
/// (`VIEWPORT_W / SCALE / 5`).
const CAMERA_LEAD: f32 = 4.0;

/// A snapshot of `walker` for [`crate::render::render`]. `frame` counts rendered frames since
/// the episode began; like Gymnasium's renderer it decides which lidar ray is drawn (one ray
/// for 20 frames out of every 100).
pub fn scene_view(walker: &BipedalWalker, frame: u32) -> SceneView {
    let terrain = walker.terrain();
    let colours = [
        (LEG_MINUS_FILL, LEG_MINUS_OUTLINE),
        (LEG_MINUS_FILL, LEG_MINUS_OUTLINE),
        (LEG_PLUS_FILL, LEG_PLUS_OUTLINE),
        (LEG_PLUS_FILL, LEG_PLUS_OUTLINE),
        (HULL_FILL, HULL_OUTLINE),
    ];
    let bodies = walker
        .body_polygons()
        .into_iter()
        .zip(colours)
        .map(|(polygon, (fill, outline))| BodyView {
            polygon,
            fill,
            outline,
        })
        .collect();
    let rays = walker.lidar_rays();
    let counter = (frame + 1) % LIDAR_RENDER_PERIOD;
    SceneView {
        scroll: walker.hull_position().0 - CAMERA_LEAD,
        terrain: terrain.points.clone(),
        obstacles: terrain
            .obstacles
            .iter()
            .map(|o| o.polygon().to_vec())
            .collect(),
        clouds: terrain.clouds.iter().map(|c| c.polygon.clone()).collect(),
        bodies,
        lidar: lidar_ray_to_draw(counter, rays.len()).map(|i| rays[i]),
    }
}
