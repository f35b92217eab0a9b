#!/usr/bin/env python3
"""Runs an exported stride policy in Gymnasium: a transfer check.

Loads a policy written by `stride export` (safetensors, format "stride-policy-1", see
tools/src/export.rs), plays its deterministic mean action, clipped to [-1, 1], in the
Gymnasium env the export names (metadata `env_id`; --env or --hardcore override it) for N
episodes, and prints the summary `stride eval` prints, the same line or (with --json) the
same JSON document, so both can be put side by side:

    python tools/gym-reference/eval_policy.py policy.safetensors
    stride eval --checkpoint runs/NAME --episodes 100

As with `stride eval`, episode i is reset with seed S + i (modulo 2^64), S being --seed or by
default TEST_SEED = 0x5EED7E5700000000 (tools/src/eval.rs), the standard test episodes.
Stride's env reset with seed s and Gymnasium's `env.reset(seed=s)` build the same terrain
and initial push, so the episodes are the same ones; the returns differ only as far as the
two simulators' arithmetic does (docs/env-fidelity.md, docs/lunar-lander.md). The
observation normalisation is frozen, as in the export. The walker's episode is "fell" when
it terminated with the hull short of the finish line (hull contact or hull x < 0: reward
-100), "finished" when it terminated with hull x beyond the finish line ((TERRAIN_LENGTH -
TERRAIN_GRASS) * TERRAIN_STEP, about 88.67 m); the lander's is "finished" when it
terminated at rest (Box2D put the lander to sleep: +100) and "fell" when it terminated
otherwise (a crash or leaving the screen). "time_limit": the TimeLimit wrapper truncated it
(1600 steps, 2000 in hardcore, 1000 for the lander).

Usage:
    python tools/gym-reference/eval_policy.py POLICY.safetensors [--episodes N] [--seed S]
        [--env ID | --hardcore] [--json]

Requires the pinned requirements.txt beside this file (numpy, gymnasium[box2d],
safetensors). Sampled actions (`stride eval --stochastic`) are not offered: stride's
sampling stream cannot be reproduced here, so they would not be the same episodes anyway.
"""

import argparse
import decimal
import json
import math
import sys

import numpy as np

import gymnasium as gym
from gymnasium.envs.box2d import bipedal_walker
from safetensors import safe_open
from safetensors.numpy import load_file

# tools/src/export.rs: EXPORT_FORMAT.
EXPORT_FORMAT = "stride-policy-1"
# tools/src/eval.rs: TEST_SEED, the first seed of the standard test episodes.
TEST_SEED = 0x5EED7E5700000000
# common/src/env/registry.rs: the registered envs.
ENV_IDS = ["BipedalWalker-v3", "BipedalWalkerHardcore-v3", "LunarLanderContinuous-v3"]
# src/eval_cmd.rs: --episodes accepts 1..=1_000_000.
MAX_EPISODES = 1_000_000
# The x the env itself compares the hull with to end an episode as finished.
FINISH_X = (
    bipedal_walker.TERRAIN_LENGTH - bipedal_walker.TERRAIN_GRASS
) * bipedal_walker.TERRAIN_STEP


class PolicyError(Exception):
    """The file is not a usable stride export."""


class Policy:
    """The exported actor: frozen normalisation, tanh hidden layers, linear head."""

    def __init__(self, path):
        try:
            with safe_open(path, "np") as f:
                meta = f.metadata() or {}
            tensors = load_file(path)
        except FileNotFoundError:
            raise PolicyError(f"{path}: no such file")
        except Exception as e:  # safetensors raises its own error type for a bad header
            raise PolicyError(f"{path} is not a safetensors file ({e})")
        fmt = meta.get("format")
        if fmt != EXPORT_FORMAT:
            raise PolicyError(
                f"{path} is not a stride export: metadata format is "
                f"{fmt!r}, expected {EXPORT_FORMAT!r} (write one with `stride export`)"
            )
        if meta.get("activation", "tanh") != "tanh":
            raise PolicyError(f"{path}: unsupported activation {meta['activation']!r}")
        try:
            self.obs_dim = int(meta["obs_dim"])
            self.act_dim = int(meta["act_dim"])
        except (KeyError, ValueError):
            raise PolicyError(f"{path}: metadata obs_dim / act_dim missing or not integers")
        try:
            # The input is the last obs_stack observations decided on, oldest first (the
            # episode's first repeated at its start); each action holds for action_repeat
            # frames (exports written before these were recorded have 1 and 1).
            self.obs_stack = int(meta.get("obs_stack", "1"))
            self.action_repeat = int(meta.get("action_repeat", "1"))
        except ValueError:
            raise PolicyError(f"{path}: metadata obs_stack / action_repeat not integers")
        if self.obs_stack < 1 or self.action_repeat < 1 or self.obs_dim % self.obs_stack:
            raise PolicyError(
                f"{path}: obs_stack {self.obs_stack} and action_repeat {self.action_repeat} "
                f"do not fit obs_dim {self.obs_dim}"
            )
        self.version = meta.get("version", "?")
        # Exports written before the env was recorded are walker policies.
        self.env_id = meta.get("env_id", "BipedalWalker-v3")

        def get(name):
            if name not in tensors:
                raise PolicyError(f"{path}: no tensor named {name}")
            return tensors[name].astype(np.float64)

        self.layers = []
        width = self.obs_dim
        i = 0
        while f"actor.{i}.weight" in tensors:
            w, b = get(f"actor.{i}.weight"), get(f"actor.{i}.bias")
            self._check(path, f"actor.{i}", w, b, width)
            self.layers.append((w, b))
            width = w.shape[0]
            i += 1
        w, b = get("actor.out.weight"), get("actor.out.bias")
        self._check(path, "actor.out", w, b, width)
        if w.shape[0] != self.act_dim:
            raise PolicyError(
                f"{path}: actor.out.weight has {w.shape[0]} rows, act_dim is {self.act_dim}"
            )
        self.out = (w, b)
        self.mean = get("obs_norm.mean")
        self.var = get("obs_norm.var")
        self.clip = float(get("obs_norm.clip").reshape(-1)[0])
        self.epsilon = float(get("obs_norm.epsilon").reshape(-1)[0])
        for name, v in (("obs_norm.mean", self.mean), ("obs_norm.var", self.var)):
            if v.shape != (self.obs_dim,):
                raise PolicyError(f"{path}: {name} has shape {list(v.shape)}, obs_dim is {self.obs_dim}")
        self.scale = 1.0 / np.sqrt(self.var + self.epsilon)

    @staticmethod
    def _check(path, name, w, b, width):
        if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
            raise PolicyError(
                f"{path}: {name} has weight {list(w.shape)} and bias {list(b.shape)}, "
                f"expected [out, {width}] and [out]"
            )

    def act(self, obs):
        """The mean action (float64, unclipped) for one raw observation, as the export's
        `forward` metadata says."""
        x = np.clip((np.asarray(obs, np.float64) - self.mean) * self.scale, -self.clip, self.clip)
        for w, b in self.layers:
            x = np.tanh(w @ x + b)
        w, b = self.out
        return w @ x + b


def run_episode(env, policy, seed):
    """One episode with the mean action: (return, length, outcome name)."""
    obs, _ = env.reset(seed=seed)
    stack = [obs] * policy.obs_stack
    total, length = 0.0, 0
    terminated = truncated = False
    while not (terminated or truncated):
        action = policy.act(np.concatenate(stack))
        if not np.all(np.isfinite(action)):
            raise PolicyError(f"the policy gave a non-finite action {action.tolist()} (seed {seed})")
        clipped = np.clip(action, -1.0, 1.0).astype(np.float32)
        for _ in range(policy.action_repeat):
            obs, reward, terminated, truncated, _ = env.step(clipped)
            total += float(reward)
            length += 1
            if terminated or truncated:
                break
        stack = stack[1:] + [obs]
    # As stride's Env::outcome: the time limit unless terminated, then the goal or not.
    u = env.unwrapped
    if not terminated:
        outcome = "time_limit"
    elif hasattr(u, "lander"):
        outcome = "fell" if u.lander.awake else "finished"
    elif u.hull.position[0] > FINISH_X:
        outcome = "finished"
    else:
        outcome = "fell"
    return total, length, outcome


def report_of(results, threshold):
    """tools/src/eval.rs EvalReport::of (population std)."""
    returns = [r["return"] for r in results]
    n = max(len(results), 1)
    mean = sum(returns) / n
    var = sum((r - mean) ** 2 for r in returns) / n
    count = lambda o: sum(1 for r in results if r["outcome"] == o)
    return {
        "episodes": len(results),
        "mean": mean,
        "std": math.sqrt(var),
        "min": min(returns, default=math.inf),
        "max": max(returns, default=-math.inf),
        "mean_length": sum(r["length"] for r in results) / n,
        "fell": count("fell"),
        "finished": count("finished"),
        "time_limit": count("time_limit"),
        "threshold": threshold,
        "solved": bool(results) and mean >= threshold,
    }


def report_line(r):
    """EvalReport's Display (Rust's {:.1} rounds half to even on the exact value, as Python)."""
    solved = (
        f"solved (mean \u2265 {r['threshold']:g})"
        if r["solved"]
        else f"not solved (mean < {r['threshold']:g})"
    )
    return (
        f"{r['episodes']} episodes: mean {r['mean']:.1f} \u00b1 {r['std']:.1f}, "
        f"min {r['min']:.1f}, max {r['max']:.1f}, mean length {r['mean_length']:.0f}; "
        f"finished {r['finished']}, fell {r['fell']}, time limit {r['time_limit']}; {solved}"
    )


def json_float(x):
    """An f64 as serde_json writes it (ryu): the shortest digits that round-trip (as Python's
    repr), in decimal notation for 1e-5 <= |x| < 1e16 (".0" on integers), otherwise as
    d.ddde-X / d.ddde+X (no zero padding)."""
    if not math.isfinite(x):
        return "null"  # serde_json's Value holds no non-finite number
    sign = "-" if math.copysign(1.0, x) < 0 else ""
    if x == 0.0:
        return sign + "0.0"
    d = decimal.Decimal(repr(abs(x))).normalize()
    _, digit_tuple, k = d.as_tuple()
    ds = "".join(map(str, digit_tuple))
    kk = len(ds) + k  # 10^(kk-1) <= |x| < 10^kk
    if 0 <= k and kk <= 16:
        return f"{sign}{ds}{'0' * k}.0"
    if 0 < kk <= 16:
        return f"{sign}{ds[:kk]}.{ds[kk:]}"
    if -5 < kk <= 0:
        return f"{sign}0.{'0' * -kk}{ds}"
    body = ds if len(ds) == 1 else f"{ds[0]}.{ds[1:]}"
    return f"{sign}{body}e{kk - 1:+d}"


def to_json(v, indent=0):
    """serde_json::to_string_pretty of a serde_json::Value: keys sorted (no preserve_order),
    two-space indent."""
    pad, inner = "  " * indent, "  " * (indent + 1)
    if isinstance(v, dict):
        if not v:
            return "{}"
        items = [f'{inner}{to_json(k)}: {to_json(v[k], indent + 1)}' for k in sorted(v)]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(v, list):
        if not v:
            return "[]"
        return "[\n" + ",\n".join(inner + to_json(x, indent + 1) for x in v) + "\n" + pad + "]"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return json_float(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    raise TypeError(type(v))


def seed_arg(text):
    try:
        s = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}")
    if not 0 <= s < 2**64:
        raise argparse.ArgumentTypeError(f"{s} is not in 0..2^64")
    return s


def episodes_arg(text):
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}")
    if not 1 <= n <= MAX_EPISODES:
        raise argparse.ArgumentTypeError(f"{n} is not in 1..={MAX_EPISODES}")
    return n


def main(argv=None):
    parser = argparse.ArgumentParser(
        description="Run a `stride export` policy (mean action, clipped to [-1, 1]) in "
        "Gymnasium (the env its metadata names) and print the summary `stride eval` prints.",
        epilog="Episode i is reset with seed SEED + i, as `stride eval` does; the default "
        "SEED is stride's standard test episodes.",
    )
    parser.add_argument("policy", metavar="POLICY.safetensors", help="file written by `stride export`")
    parser.add_argument("--episodes", type=episodes_arg, default=100, help="episodes to run (default: 100)")
    parser.add_argument(
        "--seed",
        type=seed_arg,
        default=TEST_SEED,
        help=f"seed of the first episode, decimal or 0x hex (episode i uses SEED + i); "
        f"default: {TEST_SEED}, stride eval's standard test episodes",
    )
    parser.add_argument("--env", choices=ENV_IDS, help="the Gymnasium env (default: the export's env_id)")
    parser.add_argument("--hardcore", action="store_true", help="shorthand for --env BipedalWalkerHardcore-v3")
    parser.add_argument("--json", action="store_true", help="print the report and every episode as JSON, as `stride eval --json`")
    args = parser.parse_args(argv)

    if args.env and args.hardcore:
        parser.error("--env and --hardcore exclude each other")
    try:
        policy = Policy(args.policy)
        env_id = args.env or ("BipedalWalkerHardcore-v3" if args.hardcore else policy.env_id)
        env = gym.make(env_id)
        threshold = float(env.spec.reward_threshold)
        obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
        if (policy.obs_dim, policy.act_dim) != (obs_dim * policy.obs_stack, act_dim):
            raise PolicyError(
                f"the policy is {policy.obs_dim}x{policy.act_dim}, {env_id} {obs_dim}x{act_dim}"
            )
        results = []
        for i in range(args.episodes):
            seed = (args.seed + i) % 2**64
            ret, length, outcome = run_episode(env, policy, seed)
            results.append({"seed": seed, "return": ret, "length": length, "outcome": outcome})
        env.close()
    except PolicyError as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return 1

    report = report_of(results, threshold)
    what = f"policy version {policy.version}, mean action"
    try:
        sys.stdout.reconfigure(encoding="utf-8")  # "±" and "≥", as stride writes them
    except (AttributeError, ValueError):
        pass
    if args.json:
        doc = {
            "policy": what,
            "env": env_id,
            "first_seed": args.seed,
            "report": report,
            "episodes": results,
        }
        print(to_json(doc))
    else:
        print(f"{env_id} ({what}): {report_line(report)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
