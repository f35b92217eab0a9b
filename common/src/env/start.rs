//! The walker's state right after `reset`, as Gymnasium's reset step leaves it.
//!
//! Gymnasium creates the walker with its hip joints violated by 0.53 m and its knees outside
//! their limits, and resolves that in one Box2D step inside `reset` (position projection,
//! then the continuous-collision pass stopping the falling feet at the ground; the knees are
//! left about 0.2 m apart, which the first real step closes). rapier resolves such a violation
//! with velocities and would launch the walker, so stride does not replay the creation: it
//! starts every episode from Gymnasium's post-reset state itself.
//!
//! The start pad is flat, so that state depends on nothing but the initial push `F` (a
//! horizontal force drawn from U(−5, 5) N that acts during the reset step). Each of the 30
//! body values (origin, angle, velocity and angular velocity of the hull and the four leg
//! bodies) is fitted as a quadratic in `F` over 300 recorded resets
//! (`common/data/gym-reference/start_states.json`, fitted by
//! `tools/gym-reference/fit_start.py`): one function of the push, no per-seed values. The
//! largest residuals are 1e-6 m for positions, 2e-5 rad for angles and 8e-4 rad/s for
//! angular velocities; the test below holds the fit to the data.

use super::scene::{BodyPose, StartPose};

/// `[c0, c1, c2]` per body value: value = c0 + c1·F + c2·F², in the order hull, upper(−1),
/// lower(−1), upper(+1), lower(+1), each x, y, angle, vx, vy, ω (SI units).
pub(crate) const START_FIT: [[f64; 3]; 30] = [
    [4.663645701e+00, 7.411964136e-05, -6.703917072e-08], // hull_x, max residual 1.1e-06
    [5.684340551e+00, 5.441599554e-07, -4.492511501e-08], // hull_y, max residual 8.3e-07
    [2.747272541e-03, 2.448941150e-07, -5.444448727e-08], // hull_angle, max residual 3.1e-07
    [-3.685211560e-05, 3.535593429e-03, -6.799906109e-06], // hull_vx, max residual 3.6e-05
    [-1.999998995e-01, 3.609535598e-07, 1.572595688e-08], // hull_vy, max residual 1.1e-07
    [-2.608110214e-05, -1.082355525e-04, -4.812593852e-06], // hull_w, max residual 2.6e-05
    [4.689633792e+00, 2.345225546e-05, 1.531615874e-06],  // upper0_x, max residual 8.5e-06
    [4.852405165e+00, -1.648983855e-06, 2.191107169e-08], // upper0_y, max residual 9.7e-07
    [4.491304079e-02, -8.984559213e-05, 2.858176274e-06], // upper0_angle, max residual 1.4e-05
    [4.358635836e-04, 1.686776819e-03, 8.042548414e-05],  // upper0_vx, max residual 4.3e-04
    [-2.000244175e-01, 8.929648843e-05, -4.508474519e-06], // upper0_vy, max residual 2.4e-05
    [8.472765190e-04, -3.216781625e-03, 1.563393590e-04], // upper0_w, max residual 8.3e-04
    [4.650290550e+00, -2.524618374e-05, 2.608167862e-07], // lower0_x, max residual 1.6e-06
    [3.922406285e+00, 6.677369921e-07, 1.858390638e-07],  // lower0_y, max residual 1.0e-06
    [-9.496278879e-02, -1.045716048e-05, -3.845147067e-06], // lower0_angle, max residual 2.0e-05
    [-4.712251918e-03, -2.309211142e-04, 3.077516240e-05], // lower0_vx, max residual 1.6e-04
    [-1.403346421e-04, -7.046876974e-06, 9.074714913e-07], // lower0_vy, max residual 4.9e-06
    [8.132630515e-03, 3.985086703e-04, -5.311755404e-05], // lower0_w, max residual 2.8e-04
    [4.712669332e+00, 3.137833617e-05, 7.750863221e-08],  // upper1_x, max residual 1.2e-06
    [4.852962178e+00, -3.077953131e-06, -2.759964420e-08], // upper1_y, max residual 6.9e-07
    [8.530502929e-02, -7.581387040e-05, 2.886607740e-07], // upper1_angle, max residual 2.4e-06
    [4.358623744e-04, 1.686864514e-03, 8.042541444e-05],  // upper1_vx, max residual 4.3e-04
    [-1.999764262e-01, -9.290748994e-05, 4.347070061e-06], // upper1_vy, max residual 2.3e-05
    [8.472744369e-04, -3.216626743e-03, 1.563392308e-04], // upper1_w, max residual 8.3e-04
    [4.672284924e+00, -2.207045193e-05, -2.791851704e-07], // lower1_x, max residual 1.5e-06
    [3.920290618e+00, 1.948350199e-06, 5.563706641e-08],  // lower1_y, max residual 5.6e-07
    [-6.099209028e-02, -2.698811607e-05, -7.782623807e-07], // lower1_angle, max residual 3.9e-06
    [9.585696915e-09, -5.586207885e-09, 1.476078484e-10], // lower1_vx, max residual 2.1e-07
    [8.383096078e-08, -2.335108022e-08, -7.440453088e-11], // lower1_vy, max residual 7.6e-07
    [-2.430114058e-08, 8.000113106e-09, 1.499446015e-12], // lower1_w, max residual 3.2e-07
];

/// Gymnasium's state after `reset` for an initial push of `push` newtons.
pub fn post_reset_pose(push: f32) -> StartPose {
    let f = f64::from(push);
    let value = |i: usize| {
        let [c0, c1, c2] = START_FIT[i];
        (c0 + c1 * f + c2 * f * f) as f32
    };
    let body = |b: usize| BodyPose {
        position: (value(6 * b), value(6 * b + 1)),
        angle: value(6 * b + 2),
        linvel: (value(6 * b + 3), value(6 * b + 4)),
        angvel: value(6 * b + 5),
    };
    StartPose {
        hull: body(0),
        legs: [body(1), body(2), body(3), body(4)],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_reproduces_every_recorded_start() {
        let path = crate::env::reference::data_dir().join("start_states.json");
        let text = std::fs::read_to_string(path).expect("recorded starts");
        let data: serde_json::Value = serde_json::from_str(&text).expect("json");
        let starts = data["starts"].as_array().expect("starts");
        assert!(starts.len() >= 300);
        for s in starts {
            let push = s["push"].as_f64().expect("push") as f32;
            let pose = post_reset_pose(push);
            let bodies = [
                pose.hull,
                pose.legs[0],
                pose.legs[1],
                pose.legs[2],
                pose.legs[3],
            ];
            let state = s["state"].as_array().expect("state");
            for (b, body) in bodies.iter().enumerate() {
                let ours = [
                    body.position.0,
                    body.position.1,
                    body.angle,
                    body.linvel.0,
                    body.linvel.1,
                    body.angvel,
                ];
                for (q, &v) in ours.iter().enumerate() {
                    let want = state[6 * b + q].as_f64().expect("value") as f32;
                    // Positions and angles to 1e-4, velocities to 1e-3.
                    let tolerance = if q < 3 { 1e-4 } else { 1e-3 };
                    assert!(
                        (v - want).abs() < tolerance,
                        "seed {}: body {b} value {q}: {v} vs {want}",
                        s["seed"]
                    );
                }
            }
        }
    }
}
