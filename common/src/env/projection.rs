//! Box2D's position projection (non-linear Gauss-Seidel, NGS), for the walker's first step.
//!
//! Box2D removes joint and contact position errors after the velocity solve by moving bodies
//! directly, without touching their velocities: each iteration solves every contact, then
//! every joint, as a small rigid correction weighted by the bodies' inverse masses and
//! inertias (E. Catto, "Modeling and Solving Constraints", GDC 2009; "Iterative Dynamics with
//! Temporal Coherence", 2005; the Box2D 2.3 manual). rapier instead corrects errors with
//! velocities, which is harmless for the small drift of a running simulation but launches
//! Gymnasium's start state, whose knees are 0.2 m apart (see [`super::start`]). So the first
//! step of an episode uses this projection in place of rapier's joint correction; the
//! formulas below are the standard NGS rows, with Box2D's published constants.

/// Box2D's `b2_linearSlop`: contact penetration left alone, m.
const LINEAR_SLOP: f32 = 0.005;
/// Box2D's `b2_baumgarte`: the share of a contact's position error removed per iteration.
const BAUMGARTE: f32 = 0.2;
/// Box2D's `b2_maxLinearCorrection`: the largest contact correction per iteration, m.
const MAX_LINEAR_CORRECTION: f32 = 0.2;
/// Box2D's polygon skin (`b2_polygonRadius`) on each of the two shapes in contact, m.
const POLYGON_RADIUS: f32 = 0.01;

/// A body as the projection sees it: its centre of mass and angle, and what resists moving.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Body {
    /// Centre of mass, world frame.
    pub com: (f32, f32),
    /// Rotation, rad.
    pub angle: f32,
    /// Inverse mass.
    pub inv_mass: f32,
    /// Inverse rotational inertia about the centre of mass.
    pub inv_inertia: f32,
    /// Centre of mass in the body frame (relative to the origin).
    pub local_com: (f32, f32),
}

impl Body {
    /// The body origin.
    pub fn origin(&self) -> (f32, f32) {
        let r = rotate(self.angle, self.local_com);
        (self.com.0 - r.0, self.com.1 - r.1)
    }

    /// `local` (body frame, relative to the origin) in the world frame.
    pub fn world(&self, local: (f32, f32)) -> (f32, f32) {
        let arm = self.arm(local);
        (self.com.0 + arm.0, self.com.1 + arm.1)
    }

    /// `local` (body frame, relative to the origin) relative to the centre of mass, in the
    /// world's orientation.
    fn arm(&self, local: (f32, f32)) -> (f32, f32) {
        rotate(
            self.angle,
            (local.0 - self.local_com.0, local.1 - self.local_com.1),
        )
    }
}

/// Box2D's `b2_angularSlop`: limit violation left alone, rad (2°).
const ANGULAR_SLOP: f32 = 2.0 / 180.0 * std::f32::consts::PI;
/// Box2D's `b2_maxAngularCorrection`: the largest limit correction per iteration, rad (8°).
const MAX_ANGULAR_CORRECTION: f32 = 8.0 / 180.0 * std::f32::consts::PI;

/// Which side of its range a joint's limit holds in this step (Box2D decides at the start of
/// the step, from the angle then).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum LimitState {
    /// Inside the range: no limit row.
    Inactive,
    /// At or below the lower limit.
    AtLower(f32),
    /// At or above the upper limit.
    AtUpper(f32),
}

/// A revolute joint's point constraint: `anchor_a` on body `a` coincides with `anchor_b` on
/// body `b` (body frames, relative to the origins); and its angular limit, if one holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PointJoint {
    /// Parent body index.
    pub a: usize,
    /// Child body index.
    pub b: usize,
    /// Anchor on the parent.
    pub anchor_a: (f32, f32),
    /// Anchor on the child.
    pub anchor_b: (f32, f32),
    /// The child's angle minus the parent's at assembly.
    pub reference: f32,
    /// The limit that holds in this step.
    pub limit: LimitState,
}

/// A contact of a body's core polygon with static ground, in one of the two forms Box2D's
/// edge-polygon manifolds take.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum GroundContact {
    /// The ground's face is the reference (Box2D's `e_faceA`): a point fixed on the body
    /// (a polygon vertex, or where the polygon's face crosses a terrain vertex) is kept on
    /// the outer side of a plane fixed in the world.
    OnGround {
        /// The body.
        body: usize,
        /// The point, body frame.
        point: (f32, f32),
        /// A point of the ground's core surface, world frame.
        plane_point: (f32, f32),
        /// The ground's outward normal, world frame.
        normal: (f32, f32),
    },
    /// The body's face is the reference (Box2D's `e_faceB`): a terrain vertex, fixed in the
    /// world, is kept outside the polygon's face, along the face's normal, which turns with
    /// the body; this is what lets a tilting foot slide over the vertex.
    VertexOnFace {
        /// The body.
        body: usize,
        /// The terrain vertex, world frame.
        vertex: (f32, f32),
        /// A point of the face, body frame.
        face_point: (f32, f32),
        /// The face's outward normal, body frame.
        face_normal: (f32, f32),
    },
}

impl GroundContact {
    /// The contact point (world), the normal pushing the body out, and the skins'
    /// separation (negative: overlapping).
    fn geometry(&self, bodies: &[Body]) -> (usize, (f32, f32), (f32, f32), f32) {
        match *self {
            GroundContact::OnGround {
                body,
                point,
                plane_point,
                normal,
            } => {
                let p = bodies[body].world(point);
                let separation = (p.0 - plane_point.0) * normal.0
                    + (p.1 - plane_point.1) * normal.1
                    - 2.0 * POLYGON_RADIUS;
                (body, p, normal, separation)
            }
            GroundContact::VertexOnFace {
                body,
                vertex,
                face_point,
                face_normal,
            } => {
                let b = &bodies[body];
                let plane = b.world(face_point);
                let n = rotate(b.angle, face_normal);
                let separation =
                    (vertex.0 - plane.0) * n.0 + (vertex.1 - plane.1) * n.1 - 2.0 * POLYGON_RADIUS;
                // The body is pushed against the face normal, away from the vertex.
                (body, vertex, (-n.0, -n.1), separation)
            }
        }
    }

    /// Whether Box2D's collision step keeps this point in the manifold (skins touching).
    pub fn touching(&self, bodies: &[Body]) -> bool {
        self.geometry(bodies).3 <= 0.0
    }
}

/// Runs up to `iterations` NGS iterations (contacts, then joints), stopping early once every
/// contact is within three slops and every joint within one, as Box2D does.
pub(crate) fn project(
    bodies: &mut [Body],
    joints: &[PointJoint],
    contacts: &[GroundContact],
    iterations: usize,
) {
    for _ in 0..iterations {
        let mut min_separation = 0.0f32;
        for c in contacts {
            let (index, point, n, separation) = c.geometry(bodies);
            min_separation = min_separation.min(separation);
            let body = &mut bodies[index];
            let r = (point.0 - body.com.0, point.1 - body.com.1);
            let rn = r.0 * n.1 - r.1 * n.0;
            let correction =
                (BAUMGARTE * (separation + LINEAR_SLOP)).clamp(-MAX_LINEAR_CORRECTION, 0.0);
            let k = body.inv_mass + body.inv_inertia * rn * rn;
            if k > 0.0 {
                let impulse = -correction / k;
                body.com.0 += body.inv_mass * impulse * n.0;
                body.com.1 += body.inv_mass * impulse * n.1;
                body.angle += body.inv_inertia * rn * impulse;
            }
        }
        let mut max_error = 0.0f32;
        let mut max_angular = 0.0f32;
        for j in joints {
            let (ia, ib) = (bodies[j.a].inv_inertia, bodies[j.b].inv_inertia);
            let angle = bodies[j.b].angle - bodies[j.a].angle - j.reference;
            let correction = match j.limit {
                LimitState::Inactive => 0.0,
                LimitState::AtLower(lower) => {
                    let c = angle - lower;
                    max_angular = max_angular.max(-c);
                    (c + ANGULAR_SLOP).clamp(-MAX_ANGULAR_CORRECTION, 0.0)
                }
                LimitState::AtUpper(upper) => {
                    let c = angle - upper;
                    max_angular = max_angular.max(c);
                    (c - ANGULAR_SLOP).clamp(0.0, MAX_ANGULAR_CORRECTION)
                }
            };
            if correction != 0.0 && ia + ib > 0.0 {
                let impulse = -correction / (ia + ib);
                bodies[j.a].angle -= ia * impulse;
                bodies[j.b].angle += ib * impulse;
            }
            let (a, b) = (bodies[j.a], bodies[j.b]);
            let (ra, rb) = (a.arm(j.anchor_a), b.arm(j.anchor_b));
            let error = (
                b.com.0 + rb.0 - a.com.0 - ra.0,
                b.com.1 + rb.1 - a.com.1 - ra.1,
            );
            max_error = max_error.max((error.0 * error.0 + error.1 * error.1).sqrt());
            let (ma, mb, ia, ib) = (a.inv_mass, b.inv_mass, a.inv_inertia, b.inv_inertia);
            let k11 = ma + mb + ia * ra.1 * ra.1 + ib * rb.1 * rb.1;
            let k12 = -ia * ra.0 * ra.1 - ib * rb.0 * rb.1;
            let k22 = ma + mb + ia * ra.0 * ra.0 + ib * rb.0 * rb.0;
            let det = k11 * k22 - k12 * k12;
            if det == 0.0 {
                continue;
            }
            // impulse = −K⁻¹ · error
            let impulse = (
                -(k22 * error.0 - k12 * error.1) / det,
                -(k11 * error.1 - k12 * error.0) / det,
            );
            let cross = |r: (f32, f32), p: (f32, f32)| r.0 * p.1 - r.1 * p.0;
            let a = &mut bodies[j.a];
            a.com.0 -= ma * impulse.0;
            a.com.1 -= ma * impulse.1;
            a.angle -= ia * cross(ra, impulse);
            let b = &mut bodies[j.b];
            b.com.0 += mb * impulse.0;
            b.com.1 += mb * impulse.1;
            b.angle += ib * cross(rb, impulse);
        }
        if min_separation >= -3.0 * LINEAR_SLOP
            && max_error <= LINEAR_SLOP
            && max_angular <= ANGULAR_SLOP
        {
            break;
        }
    }
}

/// `R(angle) · v`.
fn rotate(angle: f32, v: (f32, f32)) -> (f32, f32) {
    let (s, c) = angle.sin_cos();
    (v.0 * c - v.1 * s, v.0 * s + v.1 * c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rod(com: (f32, f32), angle: f32) -> Body {
        Body {
            com,
            angle,
            inv_mass: 1.0,
            inv_inertia: 10.0,
            local_com: (0.0, 0.0),
        }
    }

    #[test]
    fn a_violated_joint_is_closed_and_the_lighter_body_moves_more() {
        let mut bodies = [
            Body {
                inv_mass: 0.1,
                inv_inertia: 1.0,
                ..rod((0.0, 0.0), 0.0)
            },
            rod((0.0, -1.3), 0.0),
        ];
        let joint = PointJoint {
            a: 0,
            b: 1,
            anchor_a: (0.0, -0.5),
            anchor_b: (0.0, 0.5),
            reference: 0.0,
            limit: LimitState::Inactive,
        };
        project(&mut bodies, &[joint], &[], 60);
        let (a, b) = (bodies[0], bodies[1]);
        let (pa, pb) = (a.world(joint.anchor_a), b.world(joint.anchor_b));
        assert!((pa.0 - pb.0).abs() < 1e-4 && (pa.1 - pb.1).abs() < 1e-4);
        assert!(b.com.1 - -1.3 > 5.0 * (0.0 - a.com.1), "{a:?} {b:?}");
    }

    #[test]
    fn a_tilted_face_resting_on_a_vertex_is_pushed_along_its_normal() {
        // A box tilted clockwise whose bottom face sinks onto a vertex moves up and to the
        // right, along the face's normal, not straight up.
        let mut bodies = [rod((0.0, 0.48), -0.3)];
        let contact = GroundContact::VertexOnFace {
            body: 0,
            vertex: (0.0, 0.0),
            face_point: (0.0, -0.5),
            face_normal: (0.0, -1.0),
        };
        project(&mut bodies, &[], &[contact], 60);
        assert!(
            bodies[0].com.0 > 0.0 && bodies[0].com.1 > 0.48,
            "{:?}",
            bodies[0]
        );
    }

    #[test]
    fn a_penetrating_corner_is_pushed_out_to_the_slop() {
        let mut bodies = [rod((0.0, 0.49), 0.0)];
        let contacts = [(-0.1, -0.5), (0.1, -0.5)].map(|point| GroundContact::OnGround {
            body: 0,
            point,
            plane_point: (0.0, 0.0),
            normal: (0.0, 1.0),
        });
        project(&mut bodies, &[], &contacts, 60);
        let separation = contacts[0].geometry(&bodies).3;
        assert!(
            (-3.0 * LINEAR_SLOP..=0.0).contains(&separation),
            "{separation}"
        );
        // Sequential corrections leave only a small tilt.
        assert!(bodies[0].angle.abs() < 0.02, "{}", bodies[0].angle);
    }
}
