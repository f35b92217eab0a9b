#!/usr/bin/env python3
"""Records golden reference data from Gymnasium's LunarLanderContinuous-v3 for stride's
lander tests.

Writes, into the output folder (default: common/data/gym-reference/lander/ of this
repository):

- moons.json: for each seed, the surface points as Box2D received them, the helipad, the
  twelve terrain heights the env drew from its np_random generator and the initial force
  (its next two draws).
- traces.json + traces.f32: runs of action scripts, one fresh gym.make per run, until the
  episode ends or MAX_ROWS steps. traces.json lists the runs (seed, script, rows, offset) and
  the column names; traces.f32 holds the rows as little-endian float32, row 0 being the
  state after reset and row k the state after step k. Scripts: zero, constant (main engine
  at 0.3, right engine), sine, random (per-seed numpy stream) and heuristic (Gymnasium's own
  `heuristic` controller, closed-loop; stride replays its actions open-loop).
- random_policy.json: returns, lengths and outcomes of uniform random actions on 100 seeds,
  episode k's actions the k-th block of RANDOM_BLOCK x 2 draws of default_rng(0).

Usage: python record_lander.py [--out DIR]. Requires the pinned requirements.txt beside this
file.
"""

import argparse
import json
import math
import os

import numpy as np

import gymnasium as gym
import gymnasium.utils.seeding as seeding
from gymnasium.envs.box2d.lunar_lander import heuristic

from record import _np_random, library_versions, logged_np_random, write_traces

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_OUT = os.path.join(HERE, "..", "..", "common", "data", "gym-reference", "lander")
ENV_ID = "LunarLanderContinuous-v3"
SEEDS = list(range(20))
MOON_SEEDS = list(range(50)) + [2**32 + 5, 0x5EED7E5700000000, 2**64 - 1]
MAX_ROWS = 1000
SHORT_ROWS = 300
RANDOM_EPISODES = 100
RANDOM_BLOCK = 1000

BODY_Q = ["x", "y", "angle", "vx", "vy", "w"]
TRACE_COLUMNS = (
    ["a0", "a1"]
    + [f"{b}_{q}" for b in ["lander", "leg0", "leg1"] for q in BODY_Q]
    + [f"obs{k}" for k in range(8)]
    + ["reward", "terminated", "truncated", "awake"]
)


def record_moon(seed):
    seeding.np_random = logged_np_random
    try:
        env = gym.make(ENV_ID)
        env.reset(seed=seed)
    finally:
        seeding.np_random = _np_random
    u = env.unwrapped
    points = [list(map(float, u.sky_polys[0][0]))] + [
        list(map(float, poly[1])) for poly in u.sky_polys
    ]
    # The reset step draws two dispersion values after the reset's own draws.
    reset_draws = u._np_random.log[:-2]
    out = {
        "seed": str(seed),
        "points": points,
        "helipad": [u.helipad_x1, u.helipad_x2, u.helipad_y],
        "heights": reset_draws[0][3],
        "force": [reset_draws[-2][3], reset_draws[-1][3]],
    }
    env.close()
    return out


def state_row(env, action, reward, terminated, truncated, obs):
    u = env.unwrapped
    row = list(map(float, action))
    for body in [u.lander] + list(u.legs):
        row += [
            body.position[0],
            body.position[1],
            body.angle,
            body.linearVelocity[0],
            body.linearVelocity[1],
            body.angularVelocity,
        ]
    row += list(map(float, obs))
    row += [reward, float(terminated), float(truncated), float(u.lander.awake)]
    assert len(row) == len(TRACE_COLUMNS)
    return row


def scripts_for(seed):
    rng = np.random.default_rng(1000 + seed)
    return [
        ("zero", lambda t, obs: [0.0, 0.0], SHORT_ROWS),
        ("constant", lambda t, obs: [0.3, 0.7], SHORT_ROWS),
        ("sine", lambda t, obs: [math.sin(0.1 * t), math.cos(0.07 * t)], SHORT_ROWS),
        ("random", lambda t, obs: rng.uniform(-1, 1, size=2), SHORT_ROWS),
        ("heuristic", None, MAX_ROWS),
    ]


def record_trace(seed, script, steps):
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=seed)
    rows = [state_row(env, [0.0, 0.0], 0.0, False, False, obs)]
    for t in range(steps):
        if script is None:
            action = heuristic(env.unwrapped, obs)
        else:
            action = script(t, obs)
        action = np.asarray(action, dtype=np.float32)
        obs, reward, terminated, truncated, _ = env.step(action)
        rows.append(state_row(env, action, float(reward), terminated, truncated, obs))
        if terminated or truncated:
            break
    env.close()
    return rows


def random_policy():
    rng = np.random.default_rng(0)
    episodes = []
    for k in range(RANDOM_EPISODES):
        actions = rng.uniform(-1, 1, size=(RANDOM_BLOCK, 2)).astype(np.float32)
        env = gym.make(ENV_ID)
        env.reset(seed=k)
        total, length = 0.0, 0
        while True:
            _, reward, terminated, truncated, _ = env.step(actions[length % RANDOM_BLOCK])
            total += float(reward)
            length += 1
            if terminated or truncated:
                break
        awake = bool(env.unwrapped.lander.awake)
        env.close()
        episodes.append(
            {
                "seed": k,
                "return": total,
                "length": length,
                "terminated": bool(terminated),
                "truncated": bool(truncated),
                "at_rest": not awake,
            }
        )
    return episodes


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=DEFAULT_OUT, help="output folder")
    args = parser.parse_args()
    os.makedirs(args.out, exist_ok=True)
    versions = library_versions()
    moons = [record_moon(s) for s in MOON_SEEDS]
    with open(os.path.join(args.out, "moons.json"), "w") as f:
        json.dump({"versions": versions, "moons": moons}, f, separators=(",", ":"))
    print(f"moons: {len(moons)}")

    write_traces(
        args.out,
        versions,
        TRACE_COLUMNS,
        (
            (seed, name, record_trace(seed, script, steps))
            for seed in SEEDS
            for name, script, steps in scripts_for(seed)
        ),
    )

    with open(os.path.join(args.out, "random_policy.json"), "w") as f:
        json.dump({"versions": versions, "episodes": random_policy()}, f, indent=1)


if __name__ == "__main__":
    main()
