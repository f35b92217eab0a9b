//! The lander's world (docs/lunar-lander.md §1-2): the surface edges, the lander and its two
//! legs on motor-driven, limited revolute joints, the engines' impulses and the contact
//! flags, stepped by stride's Box2D-method solver (`crate::env::physics`) as Gymnasium's
//! Box2D steps it: 180 velocity and 60 position passes, continuous physics, sleeping on.

use super::constants::*;
use super::moon::Moon;
use crate::env::physics::joint::RevoluteJoint;
use crate::env::physics::math::Vec2;
use crate::env::physics::shape::Polygon;
use crate::env::physics::world::{StaticShape, StepSettings, World};

/// Body indices in creation order: the lander, then the legs for `i = −1` and `i = +1`.
const LANDER: usize = 0;
const LEGS: [usize; 2] = [1, 2];
/// The original's leg loop variable for each leg.
const LEG_SIDES: [f64; 2] = [-1.0, 1.0];

/// `f64 → f32`, as pybox2d passes Python floats to Box2D.
fn f(x: f64) -> f32 {
    x as f32
}

fn v(x: f64, y: f64) -> Vec2 {
    Vec2::new(f(x), f(y))
}

/// One body's state as the observation reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LanderBody {
    /// Body origin, m.
    pub position: (f32, f32),
    /// Angle, rad (not wrapped).
    pub angle: f32,
    /// Velocity of the centre of mass, m/s.
    pub linvel: (f32, f32),
    /// Angular velocity, rad/s.
    pub angvel: f32,
}

/// How hard the engines fired in a step (what the fuel cost is charged on).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EnginePower {
    /// Main engine, 0 or in `[0.5, 1]`.
    pub main: f64,
    /// Side engine, 0 or in `[0.5, 1]`.
    pub side: f64,
}

/// The lander's world and its contact flags.
#[derive(Debug, Clone)]
pub struct LanderScene {
    world: World,
    leg_contact: [bool; 2],
    lander_contact: bool,
}

impl LanderScene {
    /// Gymnasium's reset up to its reset step: the bottom edge, the surface edges, the
    /// lander at the top centre with `force` (N) on it for the first step, and the legs.
    pub fn new(moon: &Moon, force: (f64, f64)) -> LanderScene {
        let mut world = World::new(StepSettings {
            dt: f(1.0 / FPS),
            gravity: Vec2::new(0.0, GRAVITY),
            velocity_iterations: 6 * 30,
            position_iterations: 2 * 30,
            continuous: true,
            allow_sleep: true,
        });
        world.add_static(StaticShape::Edge(v(0.0, 0.0), v(W, 0.0)), FLOOR_FRICTION);
        for pair in moon.points.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            world.add_static(StaticShape::Edge(v(a.0, a.1), v(b.0, b.1)), MOON_FRICTION);
        }
        let (x0, y0) = (VIEWPORT_W / SCALE / 2.0, VIEWPORT_H / SCALE);
        let outline: Vec<(f32, f32)> = LANDER_POLY
            .iter()
            .map(|&(x, y)| (f(x / SCALE), f(y / SCALE)))
            .collect();
        let lander = world.add_body(
            Polygon::hull(&outline),
            LANDER_DENSITY,
            LANDER_FRICTION,
            v(x0, y0),
            0.0,
        );
        world.apply_force_to_center(lander, v(force.0, force.1));
        for i in LEG_SIDES {
            let leg = world.add_body(
                Polygon::boxed(f(LEG_W / SCALE), f(LEG_H / SCALE)),
                LEG_DENSITY,
                LEG_FRICTION,
                v(x0 - i * LEG_AWAY / SCALE, y0),
                f(i * 0.05),
            );
            let limits = if i < 0.0 {
                [f(0.9 - 0.5), f(0.9)]
            } else {
                [f(-0.9), f(-0.9 + 0.5)]
            };
            // pybox2d's joint definition takes the bodies' angle difference at creation as
            // the reference angle, so the limits count from the leg's initial tilt.
            let k = world.add_joint(RevoluteJoint::new(
                (lander, leg),
                (Vec2::ZERO, v(i * LEG_AWAY / SCALE, LEG_DOWN / SCALE)),
                f(i * 0.05),
                limits,
            ));
            let joint = world.joint_mut(k);
            joint.motor_speed = f(0.3 * i);
            joint.max_motor_torque = LEG_SPRING_TORQUE;
        }
        LanderScene {
            world,
            leg_contact: [false; 2],
            lander_contact: false,
        }
    }

    /// Fires the engines for an action already clipped to `[-1, 1]` (docs/lunar-lander.md
    /// §1, "Engines"): `dispersion` is the step's two draws, already divided by `SCALE`.
    /// Each engine's impulse acts at a point off the lander's centre, so it turns the lander
    /// as well as pushing it.
    pub fn fire_engines(&mut self, action: [f64; 2], dispersion: [f64; 2]) -> EnginePower {
        let angle = f64::from(self.world.angle(LANDER));
        let tip = (angle.sin(), angle.cos());
        let side = (-tip.1, tip.0);
        let p = self.world.position(LANDER);
        let (px, py) = (f64::from(p.x), f64::from(p.y));
        let mut power = EnginePower::default();
        if action[0] > 0.0 {
            power.main = (action[0].clamp(0.0, 1.0) + 1.0) * 0.5;
            let reach = MAIN_ENGINE_Y_LOCATION / SCALE + 2.0 * dispersion[0];
            let ox = tip.0 * reach + side.0 * dispersion[1];
            let oy = -tip.1 * reach - side.1 * dispersion[1];
            let impulse = v(
                -ox * MAIN_ENGINE_POWER * power.main,
                -oy * MAIN_ENGINE_POWER * power.main,
            );
            self.world
                .apply_linear_impulse(LANDER, impulse, v(px + ox, py + oy));
        }
        if action[1].abs() > 0.5 {
            let direction = action[1].signum();
            power.side = action[1].abs().clamp(0.5, 1.0);
            let across = 3.0 * dispersion[1] + direction * SIDE_ENGINE_AWAY / SCALE;
            let ox = tip.0 * dispersion[0] + side.0 * across;
            let oy = -tip.1 * dispersion[0] - side.1 * across;
            let at = v(
                px + ox - tip.0 * SIDE_ENGINE_X_OFFSET / SCALE,
                py + oy + tip.1 * SIDE_ENGINE_HEIGHT / SCALE,
            );
            let impulse = v(
                -ox * SIDE_ENGINE_POWER * power.side,
                -oy * SIDE_ENGINE_POWER * power.side,
            );
            self.world.apply_linear_impulse(LANDER, impulse, at);
        }
        power
    }

    /// Advances the world one step and applies its contact events as Gymnasium's listener
    /// does: a leg's flag is set when it begins touching any edge and cleared when it stops
    /// touching one, the last event winning; any lander contact ends the episode.
    pub fn step(&mut self) {
        self.world.step();
        for e in self.world.events() {
            if e.body == LANDER && e.begin {
                self.lander_contact = true;
            }
            if let Some(side) = LEGS.iter().position(|&l| l == e.body) {
                self.leg_contact[side] = e.begin;
            }
        }
    }

    /// The lander's state.
    pub fn lander(&self) -> LanderBody {
        self.body(LANDER)
    }

    /// The legs' states, `i = −1` first.
    pub fn legs(&self) -> [LanderBody; 2] {
        LEGS.map(|b| self.body(b))
    }

    fn body(&self, b: usize) -> LanderBody {
        let (lin, w) = self.world.velocity(b);
        LanderBody {
            position: self.world.position(b).tuple(),
            angle: self.world.angle(b),
            linvel: lin.tuple(),
            angvel: w,
        }
    }

    /// The legs' ground-contact flags.
    pub fn leg_contact(&self) -> [bool; 2] {
        self.leg_contact
    }

    /// Whether the lander's body has touched the ground in this episode.
    pub fn lander_contact(&self) -> bool {
        self.lander_contact
    }

    /// Whether the world is awake; it falls asleep once the lander and legs have been at
    /// rest for half a second (Box2D's sleep), which ends the episode as a landing.
    pub fn is_awake(&self) -> bool {
        self.world.is_awake()
    }

    /// World-space polygons of the lander, then the legs.
    pub fn body_polygons(&self) -> Vec<Vec<(f32, f32)>> {
        let leg = |_| {
            let (hw, hh) = (f(LEG_W / SCALE), f(LEG_H / SCALE));
            vec![(-hw, -hh), (hw, -hh), (hw, hh), (-hw, hh)]
        };
        let lander: Vec<(f32, f32)> = LANDER_POLY
            .iter()
            .map(|&(x, y)| (f(x / SCALE), f(y / SCALE)))
            .collect();
        std::iter::once((LANDER, lander))
            .chain(LEGS.iter().map(|&b| (b, leg(b))))
            .map(|(b, local)| {
                let xf = self.world.transform(b);
                local
                    .into_iter()
                    .map(|p| xf.apply(Vec2::from_tuple(p)).tuple())
                    .collect()
            })
            .collect()
    }
}
