#!/usr/bin/env python3
"""How much Box2D's continuous collision (time-of-impact sub-steps) shapes Gymnasium's walker.

Box2D's b2World::Step collides every contact at the start of the step, solves, and then, with
continuous physics on (Box2D's default, which Gymnasium keeps), finds the bodies that would end
the step too deep in a static shape, moves them back to the time of impact, re-collides their
contacts there and solves the rest of the step in sub-steps. This script measures both sides of
that with Gymnasium's own env:

1. Manifolds: after each of the first 60 steps of the traced runs (record.py's scripts, seeds
   0-4), each of the walker's terrain-contact manifolds is compared with
   b2CollideEdgeAndPolygon at the poses the step started from. Equal means the manifold came
   from the step's collision; different means a time-of-impact sub-step rebuilt it.
2. Returns: record.py's random-policy protocol (100 seeds, one NumPy action stream), once as
   Gymnasium runs it and once with the world's continuous physics switched off.

Usage: python tools/gym-reference/toi_effect.py  (about a minute; prints both comparisons)
"""

import numpy as np

import Box2D
import gymnasium as gym

import record


def manifolds_from_the_step_start(continuous):
    """(equal, total) manifolds of walker-terrain contacts over the traced runs."""
    equal = total = 0
    for seed in range(5):
        for _, script, steps in record.scripts_for(seed):
            env = gym.make("BipedalWalker-v3")
            obs, _ = env.reset(seed=seed)
            u = env.unwrapped
            u.world.continuousPhysics = continuous
            bodies = [u.hull] + list(u.legs)
            for t in range(min(steps, 60)):
                start = {
                    id(b): Box2D.b2Transform(Box2D.b2Vec2(b.position), Box2D.b2Rot(b.angle))
                    for b in bodies
                }
                obs, _, terminated, truncated, _ = env.step(
                    np.asarray(script(t, obs), dtype=np.float32)
                )
                for b in bodies:
                    for edge in b.contacts:
                        c = edge.contact
                        m = c.manifold
                        if m.pointCount == 0 or c.fixtureA.body in bodies:
                            continue
                        again = Box2D.b2Manifold()
                        Box2D.b2CollideEdgeAndPolygon(
                            again,
                            c.fixtureA.shape,
                            c.fixtureA.body.transform,
                            c.fixtureB.shape,
                            start[id(b)],
                        )
                        same = (
                            again.pointCount == m.pointCount
                            and again.type_ == m.type_
                            and all(
                                abs(p.localPoint[0] - q.localPoint[0]) < 1e-5
                                and abs(p.localPoint[1] - q.localPoint[1]) < 1e-5
                                for p, q in zip(m.points[: m.pointCount], again.points[: m.pointCount])
                            )
                        )
                        total += 1
                        equal += int(same)
                if terminated or truncated:
                    break
            env.close()
    return equal, total


def random_policy_returns(continuous):
    """record.random_policy's episodes, with the world's continuous physics as given."""
    original = record.make

    def make(hardcore):
        env = original(hardcore)
        env.unwrapped.world.continuousPhysics = continuous
        return env

    record.make = make
    try:
        return record.random_policy(False)
    finally:
        record.make = original


def main():
    for continuous in (True, False):
        equal, total = manifolds_from_the_step_start(continuous)
        print(
            f"continuous physics {'on ' if continuous else 'off'}: {equal} of {total} contact "
            f"manifolds ({100.0 * equal / total:.1f} %) equal a collision at the step's start poses"
        )
    for continuous in (True, False):
        episodes = random_policy_returns(continuous)
        returns = np.array([e["return"] for e in episodes])
        timeouts = sum(e["truncated"] for e in episodes)
        print(
            f"continuous physics {'on ' if continuous else 'off'}: random policy, 100 episodes: "
            f"{returns.mean():.2f} ± {returns.std():.2f} ({timeouts} time-outs)"
        )


if __name__ == "__main__":
    main()
