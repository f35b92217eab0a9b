#!/usr/bin/env python3
"""Records Box2D's contact manifolds of the walker's shapes against terrain edges and obstacle
boxes, case by case, for stride's collider tests.

stride's `common/src/env/physics/collide.rs` reimplements Box2D 2.3's narrow phase for the
walker's world: `edge_polygon` is b2CollideEdgeAndPolygon with the edge at the identity
transform and no ghost vertices (as Gymnasium creates its terrain edges), `polygons` is
b2CollidePolygons (hardcore mode's stumps, stairs and pit walls against a walker part). Its
test, `common/src/env/physics/collide_cases.rs`, holds both to the manifolds this script
records from pybox2d (Box2D 2.3.10, the build Gymnasium 1.4.0 uses). pybox2d bundles an early
Box2D 2.3: its b2CollidePolygons finds each polygon's axis by Box2D 2.3.0's local search
(b2FindMaxSeparation from the face towards the other centroid) and keeps polygon A's face
unless B's beats 0.98 * A's separation + 0.001, where later releases search every face and
use a 0.1 * linear slop tolerance; the "corner" and "tie" cases tell these apart.

Shapes are those of the walker: the thigh and shin boxes (b2PolygonShape(box=...)) and the
hull polygon (b2PolygonShape(vertices=...), which Box2D reorders when it computes the hull);
terrain edges as Gymnasium makes them (b2EdgeShape(vertices=[(x_i, y_i), (x_i+1, y_i+1)]) with
x_i = i * 14/30 m: flat, grass-like slopes and the steep edges of stairs and pits); and
obstacle boxes as Gymnasium makes them (b2PolygonShape(vertices=[...]) in the env's vertex
order: stumps of 1 to 3 terrain steps square, stair steps 4 or 5 steps wide and 1 high, pit
walls 1 step wide and 4 deep). A walker part is posed within a few cm of a face or a corner
of the edge or box (its deepest vertex from -5 cm inside to 2 cm outside the surface, which
is in contact range: Box2D's two 0.01 m skins), tilted up to 1 rad, or lying along the face
(small tilts, for two-point manifolds); "end" cases put a terrain edge's ends against a
face of the part (the hull's bottom, a lying leg's long side, slanted up to 0.3 rad to the
edge: Box2D's polygon-face manifolds); "out" cases put it 2 to 6 cm off, around the edge of
contact range, and some edge cases put it behind the edge (Box2D's back side). "tie" cases
put an upright leg's corner diagonally off a box's top corner so that two of the box's faces
find exactly the same separation (which face Box2D keeps depends on its search).

Every recorded number is a float32 value as Box2D holds it, written in the shortest decimal
form that reads back to the same float32 through a float64 parse (checked here for every
value).

Writes common/data/gym-reference/manifold_cases.json (compact JSON):

- shapes: [{"name": thigh, shin, hull, edge, stump, stair or pit, "in": the vertices the
  shape was made from ([hx, hy] for the boxes made with box=), "v": the vertices as Box2D
  stores them (shape.vertices), and for polygons "n": the face normals, "c": the centroid}].
- edge: b2CollideEdgeAndPolygon(manifold, edge, identity, polygon, xf) cases.
- polygon: b2CollidePolygons(manifold, polyA, xfA, polyB, xfB) cases; A is the obstacle box at
  the identity transform unless "swap" (then A is the walker part at xf and B the box at the
  identity: Box2D's contacts can take either order).
- each case: {"k": kind (face, corner, tilt, lying, end, out, back, tie), "a": the edge or
  box, "b": the walker part (shape indices), "xf": [px, py, sin, cos] of the walker part's
  transform (the identity is b2Transform((0, 0), b2Rot(0))), "m": the manifold: "t" (faceA
  or faceB; null where Box2D returned before setting it: a fresh manifold's type is
  e_circles), "ln", "lp" (localNormal and localPoint; null where Box2D did not set them),
  "p": the points, each [localPoint.x, localPoint.y, indexA, indexB, typeA, typeB] (the
  point's b2ContactFeature, point.id.cf; type 0 is a vertex, 1 a face)}.
- counts: cases by collider, kind, manifold type and point count.

Usage: python tools/gym-reference/record_manifolds.py [--out DIR]  (about 1 s; deterministic
from a fixed numpy seed: re-recording with the pinned requirements.txt gives the same bytes).
"""

import argparse
import json
import math
import os

import numpy as np

import Box2D as B

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_OUT = os.path.normpath(os.path.join(HERE, "..", "..", "common", "data", "gym-reference"))
SEED = 20240921

SCALE = 30.0
LEG_W, LEG_H = 8 / SCALE, 34 / SCALE
HULL_POLY = [(-30, 9), (6, 9), (34, 1), (34, -8), (-30, -8)]
TERRAIN_STEP = 14 / SCALE
TERRAIN_LENGTH = 200
TERRAIN_HEIGHT = 400 / SCALE / 4

N_EDGES = 200
CASES_PER_EDGE = 3
N_BOXES = 150
CASES_PER_BOX = 4
SWAP_SHARE = 0.15
N_TIES = 24

# A fresh manifold's fields, so that the record can tell which ones Box2D set.
UNSET = 1e30
TYPE_NAMES = {B.b2Manifold.e_faceA: "faceA", B.b2Manifold.e_faceB: "faceB"}


def f32(x):
    """The float32 value of x, as the shortest float that reads back to it."""
    v = np.float32(x)
    short = float(str(v))
    assert np.float32(short) == v, (x, short)
    return short


def vec(v):
    return [f32(v[0]), f32(v[1])]


def identity():
    """The identity transform (pybox2d's b2Transform() leaves its rotation uninitialised)."""
    return B.b2Transform((0.0, 0.0), B.b2Rot(0.0))


def xf_list(xf):
    return [f32(xf.position[0]), f32(xf.position[1]), f32(xf.q.s), f32(xf.q.c)]


class Shapes:
    """The shape table: Box2D shapes and their records."""

    def __init__(self):
        self.shapes = []
        self.records = []

    def add(self, name, made_from, shape):
        record = {"name": name, "in": made_from, "v": [vec(v) for v in shape.vertices]}
        if isinstance(shape, B.b2PolygonShape):
            assert np.float32(shape.radius) == np.float32(0.01)
            record["n"] = [vec(n) for n in shape.normals]
            record["c"] = vec(shape.centroid)
        self.shapes.append(shape)
        self.records.append(record)
        return len(self.shapes) - 1


def manifold_record(m):
    points = []
    for p in m.points[: m.pointCount]:
        cf = p.id.cf
        points.append(
            vec(p.localPoint) + [int(cf.indexA), int(cf.indexB), int(cf.typeA), int(cf.typeB)]
        )
    assert len(points) == m.pointCount
    unset = lambda v: v[0] == np.float32(UNSET) and v[1] == np.float32(UNSET)  # noqa: E731
    return {
        "t": TYPE_NAMES.get(m.type_),
        "ln": None if unset(m.localNormal) else vec(m.localNormal),
        "lp": None if unset(m.localPoint) else vec(m.localPoint),
        "p": points,
    }


def fresh_manifold():
    m = B.b2Manifold()
    m.type_ = B.b2Manifold.e_circles
    m.localNormal = (UNSET, UNSET)
    m.localPoint = (UNSET, UNSET)
    return m


def rotate(v, angle):
    s, c = math.sin(angle), math.cos(angle)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1])


def pose_against(body_vertices, target, normal, angle, gap):
    """The body origin that puts the body's deepest vertex along -normal (at the given angle)
    `gap` off the surface point `target`, measured along the outward `normal`."""
    turned = [rotate(v, angle) for v in body_vertices]
    deepest = min(turned, key=lambda v: v[0] * normal[0] + v[1] * normal[1])
    px = target[0] - deepest[0] + gap * normal[0]
    py = target[1] - deepest[1] + gap * normal[1]
    return px, py


def pose_on_face(body, target, up, angle, gap, shift, points):
    """The body origin that puts the body's face most against `up` (at the given angle) under
    `points` (world), the deepest of them `gap` off the face's plane, the face's centre
    `shift` along the face from `target`."""
    turned = [rotate(v, angle) for v in body.vertices]
    normals = [rotate(n, angle) for n in body.normals]
    i = min(range(len(normals)), key=lambda k: normals[k][0] * up[0] + normals[k][1] * up[1])
    a, b = turned[i], turned[(i + 1) % len(turned)]
    n = normals[i]
    tangent = (b[0] - a[0], b[1] - a[1])
    length = math.hypot(*tangent)
    tangent = (tangent[0] / length, tangent[1] / length)
    centre = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
    px = target[0] - centre[0] + shift * length / 2 * tangent[0]
    py = target[1] - centre[1] + shift * length / 2 * tangent[1]
    seps = [n[0] * (q[0] - a[0] - px) + n[1] * (q[1] - a[1] - py) for q in points]
    delta = min(seps) - gap
    return px + delta * n[0], py + delta * n[1]


def draw_gap(rng, kind):
    if kind == "out":
        return rng.uniform(0.02, 0.06)
    return rng.uniform(-0.05, 0.02)


def draw_angle(rng, kind, surface_angle, is_hull):
    """The walker part's angle: within 1 rad of upright, or of the surface's slope for "face"
    cases (mostly within 0.05 rad: a face on the surface); "lying" legs are turned by 90
    degrees (their long face on the surface), the hull lies on its bottom face."""
    if kind in ("face", "out", "back"):
        return surface_angle + rng.uniform(-1.0, 1.0) * float(rng.choice([0.05, 1.0]))
    if kind == "lying":
        turn = 0.0 if is_hull else float(rng.choice([-1.0, 1.0])) * math.pi / 2
        return surface_angle + turn + rng.uniform(-0.06, 0.06)
    return rng.uniform(-1.0, 1.0)


def draw_kind(rng, kinds, weights):
    return kinds[int(rng.choice(len(kinds), p=np.asarray(weights) / sum(weights)))]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=DEFAULT_OUT)
    args = parser.parse_args()
    rng = np.random.default_rng(SEED)
    table = Shapes()
    thigh = table.add(
        "thigh", [f32(LEG_W / 2), f32(LEG_H / 2)], B.b2PolygonShape(box=(LEG_W / 2, LEG_H / 2))
    )
    shin = table.add(
        "shin",
        [f32(0.8 * LEG_W / 2), f32(LEG_H / 2)],
        B.b2PolygonShape(box=(0.8 * LEG_W / 2, LEG_H / 2)),
    )
    hull_in = [(x / SCALE, y / SCALE) for x, y in HULL_POLY]
    hull = table.add("hull", [vec(v) for v in hull_in], B.b2PolygonShape(vertices=hull_in))
    bodies = [thigh, shin, hull]
    # The walker's parts, by the share of contacts they make: shins most, the hull least.
    body_weights = [0.3, 0.5, 0.2]

    def body_vertices(ib):
        return [tuple(v) for v in table.shapes[ib].vertices]

    def pick_body():
        return bodies[int(rng.choice(len(bodies), p=body_weights))]

    def transform(p, angle):
        return B.b2Transform((float(p[0]), float(p[1])), B.b2Rot(float(angle)))

    counts = {}

    def count(collider, kind, rec):
        key = f"{collider} {kind} {rec['t']} {len(rec['p'])}"
        counts[key] = counts.get(key, 0) + 1

    # --- terrain edges ---
    edge_cases = []
    for _ in range(N_EDGES):
        i = int(rng.integers(0, TERRAIN_LENGTH - 1))
        x0, x1 = i * TERRAIN_STEP, (i + 1) * TERRAIN_STEP
        y0 = TERRAIN_HEIGHT + rng.uniform(-0.6, 0.6)
        shape_kind = draw_kind(rng, ["flat", "grass", "steep"], [0.3, 0.55, 0.15])
        if shape_kind == "flat":
            y1 = y0
        elif shape_kind == "grass":
            y1 = y0 + rng.uniform(-0.12, 0.12)
        else:
            # A stair's riser (one step up or down over a step) or a pit's wall (four).
            y1 = y0 + float(rng.choice([-4.0, -1.0, 1.0, 4.0])) * TERRAIN_STEP
        v1, v2 = (x0, y0), (x1, y1)
        ie = table.add("edge", [vec(v1), vec(v2)], B.b2EdgeShape(vertices=[v1, v2]))
        edge = table.shapes[ie]
        length = math.hypot(x1 - x0, y1 - y0)
        tangent = ((x1 - x0) / length, (y1 - y0) / length)
        up = (-tangent[1], tangent[0])  # the left normal: above the terrain (x0 < x1)
        edge_angle = math.atan2(tangent[1], tangent[0])
        for _ in range(CASES_PER_EDGE):
            ib = pick_body()
            kind = draw_kind(
                rng,
                ["face", "lying", "corner", "tilt", "end", "out", "back"],
                [22, 13, 18, 20, 12, 9, 6],
            )
            normal = up if kind != "back" else (-up[0], -up[1])
            angle = draw_angle(rng, kind, edge_angle, ib == hull)
            if kind == "corner":
                t = float(rng.choice([0.0, 1.0])) + rng.uniform(-0.12, 0.12)
            else:
                t = rng.uniform(0.05, 0.95)
            target = (x0 + t * (x1 - x0), y0 + t * (y1 - y0))
            gap = draw_gap(rng, kind)
            if kind == "end":
                # The edge's ends against a face of the part (the hull's bottom, a lying
                # leg's long side, slanted to the edge): Box2D's polygon-face manifolds.
                angle = draw_angle(rng, "lying", 0.0, ib == hull) + rng.uniform(-0.3, 0.3)
                mid = ((x0 + x1) / 2, (y0 + y1) / 2)
                p = pose_on_face(
                    table.shapes[ib], mid, up, angle, gap, rng.uniform(-1.0, 1.0), [v1, v2]
                )
            else:
                p = pose_against(body_vertices(ib), target, normal, angle, gap)
            xf = transform(p, angle)
            m = fresh_manifold()
            B.b2CollideEdgeAndPolygon(m, edge, identity(), table.shapes[ib], xf)
            rec = manifold_record(m)
            count("edge", kind, rec)
            edge_cases.append({"k": kind, "a": ie, "b": ib, "xf": xf_list(xf), "m": rec})

    # --- obstacle boxes ---
    polygon_cases = []
    first_box = len(table.shapes)
    for _ in range(N_BOXES):
        i = int(rng.integers(10, TERRAIN_LENGTH - 10))
        x = i * TERRAIN_STEP
        y = TERRAIN_HEIGHT + rng.uniform(-0.6, 0.6)
        recipe = draw_kind(rng, ["stump", "stair", "pit"], [0.45, 0.35, 0.2])
        if recipe == "stump":
            counter = int(rng.integers(1, 4))
            s = counter * TERRAIN_STEP
            poly = [(x, y), (x + s, y), (x + s, y + s), (x, y + s)]
        elif recipe == "stair":
            width = int(rng.integers(4, 6))
            height = float(rng.choice([-1.0, 1.0]))
            s = int(rng.integers(0, 4))
            poly = [
                (x + (s * width) * TERRAIN_STEP, y + (s * height) * TERRAIN_STEP),
                (x + ((1 + s) * width) * TERRAIN_STEP, y + (s * height) * TERRAIN_STEP),
                (x + ((1 + s) * width) * TERRAIN_STEP, y + (-1 + s * height) * TERRAIN_STEP),
                (x + (s * width) * TERRAIN_STEP, y + (-1 + s * height) * TERRAIN_STEP),
            ]
        else:
            poly = [
                (x, y),
                (x + TERRAIN_STEP, y),
                (x + TERRAIN_STEP, y - 4 * TERRAIN_STEP),
                (x, y - 4 * TERRAIN_STEP),
            ]
            if rng.uniform() < 0.5:
                shift = int(rng.integers(1, 3)) * TERRAIN_STEP
                poly = [(px + shift, py) for px, py in poly]
        ia = table.add(recipe, [vec(v) for v in poly], B.b2PolygonShape(vertices=poly))
        box = table.shapes[ia]
        xs, ys = [v[0] for v in poly], [v[1] for v in poly]
        lo, hi = (min(xs), min(ys)), (max(xs), max(ys))
        corners = [(lo[0], hi[1]), (hi[0], hi[1]), (hi[0], lo[1]), (lo[0], lo[1])]
        for _ in range(CASES_PER_BOX):
            ib = pick_body()
            kind = draw_kind(rng, ["face", "lying", "corner", "tilt", "out"], [25, 15, 25, 25, 10])
            # The face: the top mostly, then the sides (stump and pit walls), rarely the bottom.
            face = int(rng.choice(4, p=[0.5, 0.22, 0.22, 0.06]))
            normal = [(0.0, 1.0), (-1.0, 0.0), (1.0, 0.0), (0.0, -1.0)][face]
            if face == 0:
                ends = (corners[0], corners[1])
            elif face == 1:
                ends = (corners[3], corners[0])
            elif face == 2:
                ends = (corners[2], corners[1])
            else:
                ends = (corners[3], corners[2])
            if kind == "corner":
                t = float(rng.choice([0.0, 1.0]))
                target = (ends[0][0] + t * (ends[1][0] - ends[0][0]),
                          ends[0][1] + t * (ends[1][1] - ends[0][1]))
                # Any outward direction of the corner's quadrant, and a slide along the face.
                side = (ends[1][0] - ends[0][0], ends[1][1] - ends[0][1])
                ls = math.hypot(*side)
                sign = 1.0 if t == 1.0 else -1.0
                side = (side[0] / ls * sign, side[1] / ls * sign)
                mix = rng.uniform(0.0, 1.0)
                normal = (
                    normal[0] * (1 - mix) + side[0] * mix,
                    normal[1] * (1 - mix) + side[1] * mix,
                )
                ln = math.hypot(*normal)
                normal = (normal[0] / ln, normal[1] / ln)
            else:
                t = rng.uniform(0.02, 0.98)
                target = (ends[0][0] + t * (ends[1][0] - ends[0][0]),
                          ends[0][1] + t * (ends[1][1] - ends[0][1]))
            angle = draw_angle(rng, kind, 0.0, ib == hull)
            gap = draw_gap(rng, kind)
            p = pose_against(body_vertices(ib), target, normal, angle, gap)
            xf = transform(p, angle)
            swap = bool(rng.uniform() < SWAP_SHARE)
            m = fresh_manifold()
            if swap:
                B.b2CollidePolygons(m, table.shapes[ib], xf, box, identity())
            else:
                B.b2CollidePolygons(m, box, identity(), table.shapes[ib], xf)
            rec = manifold_record(m)
            count("polygon", kind, rec)
            case = {"k": kind, "a": ia, "b": ib, "xf": xf_list(xf), "m": rec}
            if swap:
                case["swap"] = True
            polygon_cases.append(case)

    # Ties: an upright leg's bottom corner diagonally off a box's top corner, placed (to the
    # last bit) so that the box's top face and its side face find the same separation. Box2D
    # 2.3.0's b2FindMaxSeparation keeps the face it starts from (the one facing the leg's
    # centroid) where a search over every face would keep the first: these cases tell the
    # two apart.
    ties = 0
    while ties < N_TIES:
        ia = int(rng.integers(first_box, len(table.shapes)))
        box = table.shapes[ia]
        ib = [thigh, shin][int(rng.integers(0, 2))]
        hx, hy = (np.float32(h) for h in table.records[ib]["in"])
        xs = [np.float32(v[0]) for v in box.vertices]
        ys = [np.float32(v[1]) for v in box.vertices]
        right = bool(rng.uniform() < 0.5)
        cx, cy = (max(xs) if right else min(xs)), max(ys)
        # The leg's corner nearest the box's corner (the support vertex of both faces).
        vx, vy = (-hx if right else hx), -hy
        sx = np.float32(1.0 if right else -1.0)
        gap = rng.uniform(-0.015, 0.018)
        px = np.float32(cx + sx * gap - vx)
        # dx = dy in float32: the leg's height for this x, by ulps (the y grid, finer than the
        # x grid far from the origin, can miss dx: then another box).
        dx = (np.float32(vx + px) - cx) * sx
        py = np.float32(cy + dx - vy)
        for _ in range(40):
            dy = np.float32(vy + py) - cy
            if dx == dy:
                break
            py = np.nextafter(py, np.float32(np.inf) if dy < dx else np.float32(-np.inf))
        if dx != dy:
            continue
        ties += 1
        xf = transform((px, py), 0.0)
        assert xf.q.s == 0.0 and xf.q.c == 1.0
        m = fresh_manifold()
        B.b2CollidePolygons(m, box, identity(), table.shapes[ib], xf)
        rec = manifold_record(m)
        count("polygon", "tie", rec)
        polygon_cases.append({"k": "tie", "a": ia, "b": ib, "xf": xf_list(xf), "m": rec})

    result = {
        "about": "Box2D 2.3.10 (pybox2d) b2CollideEdgeAndPolygon and b2CollidePolygons on the "
        "walker's shapes; recorded by tools/gym-reference/record_manifolds.py",
        "versions": {"Box2D": B.__version__, "numpy": np.__version__},
        "shapes": table.records,
        "edge": edge_cases,
        "polygon": polygon_cases,
        "counts": dict(sorted(counts.items())),
    }
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "manifold_cases.json")
    with open(path, "w") as f:
        json.dump(result, f, separators=(",", ":"))
        f.write("\n")
    summary = {}
    for key, n in counts.items():
        collider, _, t, points = key.split()
        summary[(collider, t, points)] = summary.get((collider, t, points), 0) + n
    for key in sorted(summary):
        print(" ".join(key), summary[key])
    print(
        f"{path}: {len(edge_cases)} edge cases, {len(polygon_cases)} polygon cases, "
        f"{os.path.getsize(path)} bytes"
    )


if __name__ == "__main__":
    main()
