#!/usr/bin/env python3
"""Records Box2D's distance and time-of-impact queries on walker-like shapes for stride's tests.

stride's `common/src/env/physics/toi.rs` reimplements Box2D 2.3's b2Distance (GJK with a
simplex cache) and b2TimeOfImpact (conservative advancement on separating axes); its tests hold
the Rust functions to the answers this script records from pybox2d (Box2D 2.3.10, the build
Gymnasium 1.4.0 uses).

Shapes are those of the walker scene: the thigh and shin boxes (b2PolygonShape(box=...)), the
hull polygon (Box2D reorders its vertices when it computes the hull; the vertices are recorded
as Box2D stores them, shape.vertices), static terrain edges (b2EdgeShape) and static boxes
(b2PolygonShape(vertices=...), like hardcore mode's stumps and steps). Every recorded number is
a float32 value as Box2D holds it, written in the shortest decimal form that reads back to the
same float32 through a float64 parse (checked here for every value).

Writes common/data/gym-reference/toi_cases.json (compact JSON):

- shapes: [{"name", "r": radius, "v": [[x, y], ...]}] (body-frame vertices).
- distance: b2Distance cases, {"kind", "a", "b" (shape indices), "xa", "xb" ([px, py, sin,
  cos], the transforms), "radii" (useRadii), "pa", "pb" (witness points), "d" (distance),
  "it" (GJK iterations)}.
- toi: b2TimeOfImpact cases, {"kind", "a", "b", "sa", "sb" (sweeps as [localCenter.x,
  localCenter.y, c0.x, c0.y, c.x, c.y, a0, a, alpha0]), "tmax", "state" (unknown, failed,
  overlapped, touching or separated), "t", "at" (at time t: "xa", "xb", the sweeps'
  transforms from b2Sweep.GetTransform, and "d", "pa", "pb", the core distance between them
  with useRadii false)}.
- sweeps: b2Sweep method cases, {"s" (a sweep), "beta", "xf" (GetTransform(beta)), "alpha",
  "advanced" (the sweep after Advance(alpha)), "normalized" (the sweep after Normalize())}.

Case kinds: a box or the hull falling and tilting onto an edge or a static box from 0.001 to
0.3 m above with one 0.02 s step's motion (up to 0.2 m and 0.3 rad), grazing (moving along the
surface at about the TOI target gap), touching at t = 0, overlapping at t = 0, separated
(parallel or rising motion), fast spins (up to 6 rad in the step), moving body pairs, and a
few "wild" cases where Box2D gives up (failed): two boxes both turning by tens of radians,
found by a bounded search on a numpy stream of their own.

Usage: python tools/gym-reference/record_toi.py [--out DIR]  (about 5 s; deterministic from
a fixed numpy seed: re-recording with the pinned requirements.txt gives the same bytes).
"""

import argparse
import json
import math
import os

import numpy as np

import Box2D as B

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_OUT = os.path.normpath(os.path.join(HERE, "..", "..", "common", "data", "gym-reference"))
SEED = 20240613

SCALE = 30.0
LEG_W, LEG_H = 8 / SCALE, 34 / SCALE
HULL_POLY = [(-30, 9), (6, 9), (34, 1), (34, -8), (-30, -8)]
TERRAIN_STEP = 14 / SCALE

STATE_NAMES = {
    B.b2TOIOutput.e_unknown: "unknown",
    B.b2TOIOutput.e_failed: "failed",
    B.b2TOIOutput.e_overlapped: "overlapped",
    B.b2TOIOutput.e_touching: "touching",
    B.b2TOIOutput.e_separated: "separated",
}

# Box2D's b2TimeOfImpact target gap for two polygon skins (0.01 m each).
LINEAR_SLOP = 0.005
TARGET = max(LINEAR_SLOP, 0.02 - 3 * LINEAR_SLOP)

N_TOI_PER_KIND = {
    "fall": 170,
    "grazing": 50,
    "touching": 45,
    "overlapped": 35,
    "separated": 45,
    "spin": 40,
    "pair": 15,
}
WILD_TRIES = 200_000
WILD_FAILED = 4
N_DISTANCE = 200
N_SWEEPS = 30


def f32(x):
    """The float32 value of x, as the shortest float that reads back to it."""
    v = np.float32(x)
    short = float(str(v))
    if np.float32(short) == v:
        return short
    return float(v)


def vec(v):
    return [f32(v[0]), f32(v[1])]


def xf_list(xf):
    return [f32(xf.position[0]), f32(xf.position[1]), f32(xf.q.s), f32(xf.q.c)]


def sweep_list(s):
    return [
        f32(s.localCenter[0]),
        f32(s.localCenter[1]),
        f32(s.c0[0]),
        f32(s.c0[1]),
        f32(s.c[0]),
        f32(s.c[1]),
        f32(s.a0),
        f32(s.a),
        f32(s.alpha0),
    ]


class Shapes:
    """The shape table: Box2D shapes and their records."""

    def __init__(self):
        self.shapes = []
        self.records = []

    def add(self, name, shape):
        self.shapes.append(shape)
        self.records.append(
            {"name": name, "r": f32(shape.radius), "v": [vec(v) for v in shape.vertices]}
        )
        return len(self.shapes) - 1


def local_center(shape):
    """The body's centre of mass in its frame: the polygon's centroid (0 for boxes)."""
    if isinstance(shape, B.b2PolygonShape):
        return (float(shape.centroid[0]), float(shape.centroid[1]))
    return (0.0, 0.0)


def make_sweep(lc, c0, c, a0, a, alpha0=0.0):
    return B.b2Sweep(localCenter=lc, c0=c0, c=c, a0=float(a0), a=float(a), alpha0=float(alpha0))


def static_sweep():
    return make_sweep((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.0, 0.0)


def lowest_offset(shape, angle, lc):
    """min over vertices of y at the given angle, for a body whose centre of mass is at 0."""
    s, c = math.sin(angle), math.cos(angle)
    ys = []
    for vx, vy in shape.vertices:
        x, y = vx - lc[0], vy - lc[1]
        ys.append(s * x + c * y)
    return min(ys)


def identity():
    """The identity transform (pybox2d's b2Transform() leaves its rotation uninitialised)."""
    return B.b2Transform((0.0, 0.0), B.b2Rot(0.0))


def core_distance(shape_a, xf_a, shape_b, xf_b):
    return B.b2Distance(
        shapeA=shape_a, shapeB=shape_b, transformA=xf_a, transformB=xf_b, useRadii=False
    ).distance


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=DEFAULT_OUT)
    args = parser.parse_args()
    rng = np.random.default_rng(SEED)
    table = Shapes()
    thigh = table.add("thigh", B.b2PolygonShape(box=(LEG_W / 2, LEG_H / 2)))
    shin = table.add("shin", B.b2PolygonShape(box=(0.8 * LEG_W / 2, LEG_H / 2)))
    hull = table.add(
        "hull", B.b2PolygonShape(vertices=[(x / SCALE, y / SCALE) for x, y in HULL_POLY])
    )
    bodies = [thigh, shin, hull]

    def new_edge(x_mid, y_mid):
        """A terrain edge of one TERRAIN_STEP with a gentle random slope, through (x, y)."""
        length = TERRAIN_STEP * rng.uniform(0.6, 2.5)
        slope = rng.uniform(-0.5, 0.5)
        dx = length / math.sqrt(1 + slope * slope)
        x0, x1 = x_mid - dx / 2 * rng.uniform(0.2, 1.8), x_mid + dx / 2 * rng.uniform(0.2, 1.8)
        y0, y1 = y_mid + slope * (x0 - x_mid), y_mid + slope * (x1 - x_mid)
        return table.add("edge", B.b2EdgeShape(vertices=[(x0, y0), (x1, y1)])), slope

    def new_static_box(x_mid, y_top):
        """A static axis-aligned box (a stump or step) whose top is at y_top."""
        w = rng.uniform(0.2, 1.2)
        h = rng.uniform(0.2, 1.0)
        x0 = x_mid - w * rng.uniform(0.2, 0.8)
        poly = [(x0, y_top - h), (x0 + w, y_top - h), (x0 + w, y_top), (x0, y_top)]
        return table.add("static box", B.b2PolygonShape(vertices=poly)), 0.0

    def new_ground(x_mid, y_mid):
        if rng.uniform() < 0.75:
            return new_edge(x_mid, y_mid)
        return new_static_box(x_mid, y_mid)

    def toi_case(kind, ia, sa, ib, sb, t_max=1.0):
        state, t = B.b2TimeOfImpact(
            shapeA=table.shapes[ia],
            shapeB=table.shapes[ib],
            sweepA=sa,
            sweepB=sb,
            tMax=float(t_max),
        )
        xa = sa.GetTransform(float(np.float32(t)))
        xb = sb.GetTransform(float(np.float32(t)))
        out = B.b2Distance(
            shapeA=table.shapes[ia],
            shapeB=table.shapes[ib],
            transformA=xa,
            transformB=xb,
            useRadii=False,
        )
        return {
            "kind": kind,
            "a": ia,
            "b": ib,
            "sa": sweep_list(sa),
            "sb": sweep_list(sb),
            "tmax": f32(t_max),
            "state": STATE_NAMES[state],
            "t": f32(t),
            "at": {
                "xa": xf_list(xa),
                "xb": xf_list(xb),
                "d": f32(out.distance),
                "pa": vec(out.pointA),
                "pb": vec(out.pointB),
            },
        }

    def body_over_ground(gap_range, log_uniform=False):
        """A walker body whose lowest corner is a gap from gap_range above a ground shape
        (measured vertically at the body's x; the true distance is what Box2D finds), and the
        ground's slope."""
        ib = bodies[rng.integers(0, len(bodies))]
        shape = table.shapes[ib]
        lc = local_center(shape)
        x = rng.uniform(-2.0, 2.0)
        y = rng.uniform(3.0, 6.0)
        ig, slope = new_ground(x, y)
        a0 = rng.uniform(-1.6, 1.6) if rng.uniform() < 0.7 else rng.uniform(-7.0, 7.0)
        if log_uniform:
            gap = gap_range[0] * (gap_range[1] / gap_range[0]) ** rng.uniform()
        else:
            gap = rng.uniform(*gap_range)
        cy = y - lowest_offset(shape, a0, lc) + gap
        return ib, lc, (x, cy), a0, ig, slope

    def ordered(kind, ib, sweep_b, ig, sweep_g):
        """The body and the ground in a random order (Box2D's contacts take either)."""
        if rng.uniform() < 0.5:
            return toi_case(kind, ib, sweep_b, ig, sweep_g)
        return toi_case(kind, ig, sweep_g, ib, sweep_b)

    tois = []
    for _ in range(N_TOI_PER_KIND["fall"]):
        ib, lc, c0, a0, ig, _ = body_over_ground((0.001, 0.3), log_uniform=True)
        dy = -rng.uniform(0.0, 0.2)
        dx = rng.uniform(-0.08, 0.08)
        da = rng.uniform(-0.3, 0.3)
        c = (c0[0] + dx, c0[1] + dy)
        tois.append(ordered("fall", ib, make_sweep(lc, c0, c, a0, a0 + da), ig, static_sweep()))

    for _ in range(N_TOI_PER_KIND["grazing"]):
        # Along the ground's slope at about the target gap, sinking a little or rising.
        ib, lc, c0, a0, ig, slope = body_over_ground((0.002, 0.012))
        d = rng.uniform(0.02, 0.2) * rng.choice([-1.0, 1.0]) / math.sqrt(1 + slope * slope)
        c = (c0[0] + d, c0[1] + d * slope + rng.uniform(-0.01, 0.005))
        da = rng.uniform(-0.02, 0.02)
        tois.append(
            ordered("grazing", ib, make_sweep(lc, c0, c, a0, a0 + da), ig, static_sweep())
        )

    made = 0
    while made < N_TOI_PER_KIND["touching"]:
        # Touching at t = 0: the core gap is below target + tolerance.
        ib, lc, c0, a0, ig, _ = body_over_ground((0.0005, 0.012))
        shape = table.shapes[ib]
        xf = make_sweep(lc, c0, c0, a0, a0).GetTransform(0.0)
        d = core_distance(shape, xf, table.shapes[ig], identity())
        if not 0.0 < d < TARGET + 0.25 * LINEAR_SLOP:
            continue
        c = (c0[0] + rng.uniform(-0.1, 0.1), c0[1] - rng.uniform(0.0, 0.2))
        da = rng.uniform(-0.3, 0.3)
        tois.append(
            ordered("touching", ib, make_sweep(lc, c0, c, a0, a0 + da), ig, static_sweep())
        )
        made += 1

    for _ in range(N_TOI_PER_KIND["overlapped"]):
        ib, lc, c0, a0, ig, _ = body_over_ground((-0.15, -0.002))
        c = (c0[0] + rng.uniform(-0.1, 0.1), c0[1] - rng.uniform(0.0, 0.2))
        da = rng.uniform(-0.3, 0.3)
        tois.append(
            ordered("overlapped", ib, make_sweep(lc, c0, c, a0, a0 + da), ig, static_sweep())
        )

    for _ in range(N_TOI_PER_KIND["separated"]):
        ib, lc, c0, a0, ig, _ = body_over_ground((0.01, 0.3))
        if rng.uniform() < 0.5:
            c = (c0[0] + rng.uniform(-0.2, 0.2), c0[1] + rng.uniform(0.0, 0.2))
        else:
            c = (c0[0] + rng.uniform(-0.2, 0.2), c0[1])
        da = rng.uniform(-0.05, 0.05)
        tois.append(
            ordered("separated", ib, make_sweep(lc, c0, c, a0, a0 + da), ig, static_sweep())
        )

    for _ in range(N_TOI_PER_KIND["spin"]):
        # A long box or the hull turning fast close to the ground.
        ib, lc, c0, a0, ig, _ = body_over_ground((0.0, 0.08))
        da = rng.choice([-1.0, 1.0]) * rng.uniform(1.5, 6.0)
        c = (c0[0] + rng.uniform(-0.3, 0.3), c0[1] - rng.uniform(0.0, 0.4))
        tois.append(ordered("spin", ib, make_sweep(lc, c0, c, a0, a0 + da), ig, static_sweep()))

    for _ in range(N_TOI_PER_KIND["pair"]):
        # Two moving walker bodies (Box2D computes these for bullets only, but the algorithm
        # is the same).
        ia = bodies[rng.integers(0, len(bodies))]
        ib = bodies[rng.integers(0, len(bodies))]
        la, lb = local_center(table.shapes[ia]), local_center(table.shapes[ib])
        ca = (rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2))
        cb = (ca[0] + rng.uniform(0.4, 1.5) * rng.choice([-1.0, 1.0]), ca[1] + rng.uniform(-1, 1))
        aa, ab = rng.uniform(-3, 3), rng.uniform(-3, 3)
        ta = (ca[0] + (cb[0] - ca[0]) * rng.uniform(0, 1.2), ca[1] + rng.uniform(-0.3, 0.3))
        tb = (cb[0] - (cb[0] - ca[0]) * rng.uniform(0, 0.6), cb[1] + rng.uniform(-0.3, 0.3))
        sa = make_sweep(la, ca, ta, aa, aa + rng.uniform(-0.5, 0.5))
        sb = make_sweep(lb, cb, tb, ab, ab + rng.uniform(-0.5, 0.5))
        tois.append(toi_case("pair", ia, sa, ib, sb))

    # Box2D gives up (failed) on about 1 in 10^4 wild sweeps: two boxes both spinning by
    # tens of radians in the step. A stream of its own, so that the cases above stay put.
    wild = np.random.default_rng(SEED + 1)
    failed = 0
    for _ in range(WILD_TRIES):
        if failed == WILD_FAILED:
            break
        hx, hy = wild.uniform(0.1, 1.0, 2)
        gx, gy = wild.uniform(0.1, 1.5, 2)
        ia = table.add("wild box", B.b2PolygonShape(box=(float(hx), float(hy))))
        ib = table.add("wild box", B.b2PolygonShape(box=(float(gx), float(gy))))
        a0, b0 = wild.uniform(-3, 3, 2)
        ca = wild.uniform(-2, 2, 2)
        sa = make_sweep(
            tuple(wild.uniform(-1, 1, 2)),
            tuple(ca),
            tuple(ca + wild.uniform(-3, 3, 2)),
            a0,
            a0 + wild.choice([-1.0, 1.0]) * wild.uniform(15, 60),
        )
        sb = make_sweep(
            (0.0, 0.0),
            (0.0, 0.0),
            tuple(wild.uniform(-1, 1, 2)),
            b0,
            b0 + wild.choice([-1.0, 1.0]) * wild.uniform(15, 30),
        )
        state, _ = B.b2TimeOfImpact(
            shapeA=table.shapes[ia], shapeB=table.shapes[ib], sweepA=sa, sweepB=sb, tMax=1.0
        )
        if state == B.b2TOIOutput.e_failed:
            tois.append(toi_case("wild", ia, sa, ib, sb))
            failed += 1
        else:
            table.shapes.pop()
            table.shapes.pop()
            table.records.pop()
            table.records.pop()

    distances = []
    for k in range(N_DISTANCE):
        ia = bodies[rng.integers(0, len(bodies))]
        x, y = rng.uniform(-2, 2), rng.uniform(-1, 3)
        if k % 4 == 3:
            ib = bodies[rng.integers(0, len(bodies))]
            xb = B.b2Transform(
                (x + rng.uniform(-1.5, 1.5), y + rng.uniform(-1.5, 1.5)),
                B.b2Rot(float(rng.uniform(-3.2, 3.2))),
            )
            kind = "pair"
        else:
            ib, _ = new_ground(x, y)
            xb = identity()
            kind = "ground"
        shape = table.shapes[ia]
        a0 = float(rng.uniform(-3.2, 3.2))
        gap = rng.choice([rng.uniform(-0.3, 0.0), rng.uniform(0.0, 0.03), rng.uniform(0.0, 1.0)])
        lc = local_center(shape)
        cy = y - lowest_offset(shape, a0, lc) + gap
        xa = make_sweep(lc, (x, cy), (x, cy), a0, a0).GetTransform(0.0)
        radii = bool(rng.uniform() < 0.5)
        if rng.uniform() < 0.5:
            ia, ib, xa, xb = ib, ia, xb, xa
        out = B.b2Distance(
            shapeA=table.shapes[ia],
            shapeB=table.shapes[ib],
            transformA=xa,
            transformB=xb,
            useRadii=radii,
        )
        distances.append(
            {
                "kind": kind,
                "a": ia,
                "b": ib,
                "xa": xf_list(xa),
                "xb": xf_list(xb),
                "radii": radii,
                "pa": vec(out.pointA),
                "pb": vec(out.pointB),
                "d": f32(out.distance),
                "it": int(out.iterations),
            }
        )

    sweeps = []
    for _ in range(N_SWEEPS):
        lc = (rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1))
        c0 = (rng.uniform(-5, 5), rng.uniform(-5, 5))
        c = (c0[0] + rng.uniform(-0.3, 0.3), c0[1] + rng.uniform(-0.3, 0.3))
        a0 = rng.uniform(-20, 20)
        alpha0 = rng.choice([0.0, rng.uniform(0.0, 0.9)])
        s = make_sweep(lc, c0, c, a0, a0 + rng.uniform(-1, 1), alpha0)
        beta = float(np.float32(rng.uniform(0, 1)))
        alpha = float(np.float32(alpha0 + (1 - alpha0) * rng.uniform(0, 1)))
        case = {"s": sweep_list(s), "beta": f32(beta), "xf": xf_list(s.GetTransform(beta))}
        advanced = make_sweep(s.localCenter, s.c0, s.c, s.a0, s.a, s.alpha0)
        advanced.Advance(alpha)
        normalized = make_sweep(s.localCenter, s.c0, s.c, s.a0, s.a, s.alpha0)
        normalized.Normalize()
        case.update(
            {
                "alpha": f32(alpha),
                "advanced": sweep_list(advanced),
                "normalized": sweep_list(normalized),
            }
        )
        sweeps.append(case)

    states = {}
    for case in tois:
        states[case["state"]] = states.get(case["state"], 0) + 1
    result = {
        "about": "Box2D 2.3.10 (pybox2d) b2Distance and b2TimeOfImpact on walker-like shapes; "
        "recorded by tools/gym-reference/record_toi.py",
        "versions": {"Box2D": B.__version__, "numpy": np.__version__},
        "shapes": table.records,
        "distance": distances,
        "toi": tois,
        "sweeps": sweeps,
    }
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "toi_cases.json")
    with open(path, "w") as f:
        json.dump(result, f, separators=(",", ":"))
        f.write("\n")
    print(
        f"{path}: {len(tois)} TOI cases {dict(sorted(states.items()))}, "
        f"{len(distances)} distance cases, {len(sweeps)} sweep cases, "
        f"{os.path.getsize(path)} bytes"
    )


if __name__ == "__main__":
    main()
