#!/usr/bin/env python3
"""Records golden reference data from Gymnasium's BipedalWalker for stride's fidelity tests.

Writes, into the output folder (default: common/data/gym-reference/ of this repository):

- terrains.json: for each seed and mode, the surface points (terrain_x, terrain_y), the
  obstacle polygons as Box2D stores them, the clouds, every draw the env made from its
  np_random generator during reset (method, arguments, result; the last one is the hull's
  initial push) and the hull's initial push itself.
- traces.json + traces.f32: open-loop and closed-loop runs, one fresh gym.make per run.
  traces.json lists the runs (seed, script, number of rows, offset into traces.f32) and the
  column names; traces.f32 holds the rows as little-endian float32, row 0 being the state
  after reset and row k the state after the k-th step.
- rng_vectors.json: SeedSequence state words and the first PCG64 outputs for a few seeds.
- start_states.json: the push and every body's state after reset for 300 seeds, which
  stride's simulated reset step is tested against.
- random_policy.json: returns, lengths and outcomes of uniform random actions on 100 seeds,
  in both modes ("normal": BipedalWalker-v3, "hardcore": BipedalWalkerHardcore-v3), each
  mode's actions drawn from one numpy stream of its own (see random_policy()).

Usage: python record.py [--out DIR]. Requires the pinned requirements.txt beside this file.
"""

import argparse
import json
import math
import os
import sys

import numpy as np

import gymnasium as gym
import gymnasium.utils.seeding as seeding

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_OUT = os.path.join(HERE, "..", "..", "common", "data", "gym-reference")

TRACE_SEEDS = list(range(20))
# Terrain seeds: the trace seeds, more small ones, and multi-word seeds (stride's test set
# starts at 0x5EED7E5700000000; training seeds are run_seed * 2**40 + ...).
TERRAIN_SEEDS = list(range(50)) + [
    2**32 - 1,
    2**32,
    2**32 + 5,
    1 * 2**40 + 7,
    0x5EED7E5700000000,
    0x5EED7E5700000000 + 99,
    2**64 - 1,
]
# Steps recorded per run; zero-action runs go on to the fall (about 120 steps).
TRACE_STEPS = 120
ZERO_STEPS = 400
RANDOM_EPISODES = 100
RANDOM_BLOCK = 1600


class LoggedGenerator:
    """Delegates to a numpy Generator and logs every draw the env makes."""

    def __init__(self, generator):
        self._g = generator
        self.log = []

    def uniform(self, low=0.0, high=1.0, size=None):
        r = self._g.uniform(low, high, size)
        self.log.append(["uniform", float(low), float(high), float(r) if size is None else r.tolist()])
        return r

    def integers(self, low, high=None, size=None):
        r = self._g.integers(low, high, size)
        self.log.append(["integers", int(low), int(high), int(r)])
        return r

    def random(self, size=None):
        r = self._g.random(size)
        self.log.append(["random", float(r)])
        return r

    def __getattr__(self, name):
        return getattr(self._g, name)


def logged_np_random(seed):
    """gymnasium.utils.seeding.np_random, returning a logging proxy of the generator."""
    generator, used = _np_random(seed)
    return LoggedGenerator(generator), used


_np_random = seeding.np_random


def make(hardcore):
    return gym.make("BipedalWalkerHardcore-v3" if hardcore else "BipedalWalker-v3")


def record_terrain(seed, hardcore):
    seeding.np_random = logged_np_random
    try:
        env = make(hardcore)
        env.reset(seed=seed)
    finally:
        seeding.np_random = _np_random
    u = env.unwrapped
    draws = u._np_random.log
    obstacles = []
    for body in u.terrain:
        for fixture in body.fixtures:
            shape = fixture.shape
            if isinstance(shape, __import__("Box2D").b2PolygonShape):
                obstacles.append([list(map(float, v)) for v in shape.vertices])
    push = draws[-1]
    assert push[0] == "uniform" and push[1] == -5.0
    out = {
        "seed": seed,
        "hardcore": hardcore,
        "terrain_x": [float(v) for v in u.terrain_x],
        "terrain_y": [float(v) for v in u.terrain_y],
        "obstacles": obstacles,
        "clouds": [[[float(a), float(b)] for a, b in poly] for poly, _, _ in u.cloud_poly],
        "draws": draws,
        "push": push[3],
    }
    env.close()
    return out


TRACE_COLUMNS = (
    ["a0", "a1", "a2", "a3"]
    + [
        f"{body}_{q}"
        for body in ["hull", "upper0", "lower0", "upper1", "lower1"]
        for q in ["x", "y", "angle", "vx", "vy", "w"]
    ]
    + [f"joint{k}_{q}" for k in range(4) for q in ["angle", "speed"]]
    + [f"obs{i}" for i in range(24)]
    + ["reward", "terminated", "truncated", "touching0", "touching1"]
)


def state_row(env, action, reward, terminated, truncated, obs):
    u = env.unwrapped
    row = list(map(float, action))
    for body in [u.hull] + list(u.legs):
        row += [
            body.position[0],
            body.position[1],
            body.angle,
            body.linearVelocity[0],
            body.linearVelocity[1],
            body.angularVelocity,
        ]
    for joint in u.joints:
        row += [joint.angle, joint.speed]
    row += list(map(float, obs))
    touching = []
    for lower in (u.legs[1], u.legs[3]):
        n = 0
        for edge in lower.contacts:
            if edge.contact.touching:
                n += 1
        touching.append(n)
    row += [reward, float(terminated), float(truncated)] + touching
    assert len(row) == len(TRACE_COLUMNS)
    return row


# --- action scripts. Open-loop scripts map the step index t = k - 1 to an action. ---


def script_zero(t, obs):
    return [0.0, 0.0, 0.0, 0.0]


def script_constant(t, obs):
    return [0.5, -0.3, -0.5, 0.3]


def script_sine(t, obs):
    return [math.sin(0.1 * t), math.cos(0.13 * t), -math.sin(0.1 * t), math.sin(0.07 * t)]


def make_random(seed):
    rng = np.random.default_rng(10_000 + seed)

    def script(t, obs):
        return rng.uniform(-1, 1, size=4).astype(np.float32).tolist()

    return script


def pd(target, obs, gains=(4.0, 0.5)):
    """PD control of the four joints towards target angles, from the observation."""
    kp, kd = gains
    angles = [obs[4], obs[6] - 1.0, obs[9], obs[11] - 1.0]
    speeds = [obs[5] * 4.0, obs[7] * 6.0, obs[10] * 4.0, obs[12] * 6.0]
    return [float(np.clip(kp * (g - a) - kd * s, -1, 1)) for g, a, s in zip(target, angles, speeds)]


def script_stand(t, obs):
    """Holds a slightly crouched posture, leaning the hips against the hull's tilt."""
    lean = -1.5 * obs[0]
    return pd([0.25 + lean, -0.6, -0.25 + lean, -0.6], obs)


def script_gait(t, obs):
    """A phase-clocked gait: hip and knee targets alternate every 25 steps, with hull-angle
    feedback on the hips."""
    phase = 2 * math.pi * t / 50
    lean = -2.0 * obs[0]
    hip = 0.45 * math.sin(phase)
    knee = -0.7 - 0.4 * max(0.0, math.cos(phase))
    knee1 = -0.7 - 0.4 * max(0.0, -math.cos(phase))
    return pd([hip + lean, knee, -hip + lean, knee1], obs, gains=(5.0, 0.4))


def scripts_for(seed):
    return [
        ("zero", script_zero, ZERO_STEPS),
        ("constant", script_constant, TRACE_STEPS),
        ("sine", script_sine, TRACE_STEPS),
        ("random", make_random(seed), TRACE_STEPS),
        ("stand", script_stand, TRACE_STEPS),
        ("gait", script_gait, TRACE_STEPS),
    ]


def record_trace(seed, script, steps):
    env = make(False)
    obs, _ = env.reset(seed=seed)
    rows = [state_row(env, [0.0] * 4, 0.0, False, False, obs)]
    for t in range(steps):
        action = np.asarray(script(t, obs), dtype=np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        rows.append(state_row(env, action, float(reward), terminated, truncated, obs))
        if terminated or truncated:
            break
    env.close()
    return rows


def random_policy(hardcore):
    """Uniform random actions: one stream, default_rng(0); episode k (reset seed k) uses the
    k-th block of RANDOM_BLOCK x 4 draws (rng.uniform(-1, 1, size=(1600, 4)) as float32),
    whatever its length, so the same actions can be replayed by any port of the env."""
    rng = np.random.default_rng(0)
    episodes = []
    for k in range(RANDOM_EPISODES):
        actions = rng.uniform(-1, 1, size=(RANDOM_BLOCK, 4)).astype(np.float32)
        env = make(hardcore)
        env.reset(seed=k)
        total, length = 0.0, 0
        while True:
            _, reward, terminated, truncated, _ = env.step(actions[length % RANDOM_BLOCK])
            total += float(reward)
            length += 1
            if terminated or truncated:
                break
        env.close()
        episodes.append(
            {
                "seed": k,
                "return": total,
                "length": length,
                "terminated": bool(terminated),
                "truncated": bool(truncated),
                "first_action": actions[0].tolist(),
            }
        )
    return episodes


BODY_COLUMNS = [
    f"{body}_{q}"
    for body in ["hull", "upper0", "lower0", "upper1", "lower1"]
    for q in ["x", "y", "angle", "vx", "vy", "w"]
]


def start_states(seeds):
    """The push and the 30 body values after reset, fresh env per seed."""
    out = []
    for seed in seeds:
        seeding.np_random = logged_np_random
        try:
            env = make(False)
            obs, _ = env.reset(seed=seed)
        finally:
            seeding.np_random = _np_random
        u = env.unwrapped
        row = []
        for body in [u.hull] + list(u.legs):
            row += [body.position[0], body.position[1], body.angle]
            row += [body.linearVelocity[0], body.linearVelocity[1], body.angularVelocity]
        out.append({"seed": seed, "push": u._np_random.log[-1][3], "state": row,
                    "contacts": [float(obs[8]), float(obs[13])]})
        env.close()
    return out


def library_versions():
    """The versions the recording was made with, stored beside the data."""
    return {
        "gymnasium": gym.__version__,
        "numpy": np.__version__,
        "Box2D": __import__("Box2D").__version__,
        "python": sys.version.split()[0],
    }


def write_traces(out, versions, columns, runs):
    """Writes traces.f32 (every row, little-endian float32) and traces.json (the columns and,
    per run, its seed, script, row count and offset) from (seed, script, rows) triples."""
    meta_runs, blob, offset = [], [], 0
    for seed, name, rows in runs:
        meta_runs.append({"seed": seed, "script": name, "rows": len(rows), "offset": offset})
        offset += len(rows)
        blob.extend(rows)
    np.asarray(blob, dtype="<f4").tofile(os.path.join(out, "traces.f32"))
    meta = {"versions": versions, "columns": columns, "runs": meta_runs}
    with open(os.path.join(out, "traces.json"), "w") as f:
        json.dump(meta, f, indent=1)
    print(f"traces: {len(meta_runs)} runs, {offset} rows")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=DEFAULT_OUT, help="output folder")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    versions = library_versions()

    vectors = []
    for seed in [0, 1, 42, 2**32 - 1, 2**32 + 5, 0x5EED7E5700000000, 2**64 - 1]:
        seq = np.random.SeedSequence(seed)
        state = seq.generate_state(4, np.uint64)
        raw = np.random.PCG64(np.random.SeedSequence(seed)).random_raw(3)
        vectors.append(
            {"seed": str(seed), "state": [str(w) for w in state], "raw": [str(w) for w in raw]}
        )
    with open(os.path.join(args.out, "rng_vectors.json"), "w") as f:
        json.dump({"versions": versions, "vectors": vectors}, f, indent=1)

    with open(os.path.join(args.out, "start_states.json"), "w") as f:
        json.dump(
            {"versions": versions, "columns": BODY_COLUMNS, "starts": start_states(range(300))},
            f,
        )

    terrains = [record_terrain(s, h) for h in (False, True) for s in TERRAIN_SEEDS]
    with open(os.path.join(args.out, "terrains.json"), "w") as f:
        json.dump({"versions": versions, "terrains": terrains}, f, separators=(",", ":"))
    print(f"terrains: {len(terrains)}")

    write_traces(
        args.out,
        versions,
        TRACE_COLUMNS,
        (
            (seed, name, record_trace(seed, script, steps))
            for seed in TRACE_SEEDS
            for name, script, steps in scripts_for(seed)
        ),
    )

    result = {
        "versions": versions,
        "protocol": random_policy.__doc__.strip(),
        "normal": random_policy(False),
        "hardcore": random_policy(True),
    }
    with open(os.path.join(args.out, "random_policy.json"), "w") as f:
        json.dump(result, f, indent=1)
    for mode in ("normal", "hardcore"):
        returns = np.array([e["return"] for e in result[mode]])
        print(f"random policy ({mode}): mean {returns.mean():.3f} std {returns.std():.3f}")


if __name__ == "__main__":
    main()
