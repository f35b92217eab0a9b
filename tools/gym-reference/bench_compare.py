#!/usr/bin/env python3
"""Side-by-side speed of Gymnasium's env, Stable-Baselines3's PPO and stride, back to back.

Runs, in one process session on one machine, so that the figures are comparable:

1. Gymnasium's env: `gym.make("BipedalWalker-v3")` (and Hardcore) stepped with uniform
   random actions from a seeded NumPy stream, resetting when an episode ends; env steps per
   second of wall time on one thread, median of --runs runs of --env-steps steps.
2. `stride bench env` (release build): the same measurement on stride's env.
3. SB3's PPO on BipedalWalker-v3 with SB3's usual settings (8 envs in a DummyVecEnv, n_steps
   2048, batch 256, 10 epochs), and with stride's default preset (32 envs, n_steps 2048, batch
   64, 10 epochs, gamma 0.999, clip 0.18, VecNormalize on observations and rewards; the preset
   is deploy/configs/bipedal-walker.toml), torch on --torch-threads threads; env steps per
   second of wall time over --sb3-updates whole rollout + update cycles.
4. `stride train` with the default preset for --stride-updates updates (2 local actors), its
   own figure "N env steps trained in X s = Y steps/s".

and prints each figure and the ratios stride/Gymnasium (env) and stride/SB3 (training, the
same preset on both sides). With --json FILE it also writes every figure and the raw runs.

Usage (from the repository root, with the venv of requirements-bench.txt):
    python tools/gym-reference/bench_compare.py [--json docs/results/bench-compare.json]

SB3 brings torch, so these requirements are separate from requirements.txt and stay out of
CI. Figures depend on the machine and its load: quote ratios from one run of this script.
"""

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import time

import numpy as np

import gymnasium as gym


def gym_env_speed(env_id, steps, runs, seed):
    """Median env steps/s of `env_id` with uniform random actions, and the raw runs."""
    rates = []
    for r in range(runs):
        env = gym.make(env_id)
        rng = np.random.default_rng(seed + r)
        env.reset(seed=seed + r)
        low, high = env.action_space.low, env.action_space.high
        start = time.perf_counter()
        episode = 0
        for _ in range(steps):
            action = rng.uniform(low, high).astype(np.float32)
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                episode += 1
                env.reset(seed=seed + r + 1000 * episode)
        rates.append(steps / (time.perf_counter() - start))
        env.close()
    return statistics.median(rates), rates


def stride_bin(repo):
    """Builds stride in release mode and returns the binary's path."""
    subprocess.run(
        ["cargo", "build", "--release", "--quiet", "--bin", "stride"], cwd=repo, check=True
    )
    return os.path.join(repo, "target", "release", "stride")


def stride_env_speed(binary, steps, runs):
    """`stride bench env` medians per env id, and its raw output."""
    out = subprocess.run(
        [binary, "bench", "env", "--steps", str(steps), "--runs", str(runs)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    medians = {}
    for line in out.splitlines():
        m = re.match(r"^(\S+)\s+median\s+(\d+) steps/s", line)
        if m:
            medians[m.group(1)] = float(m.group(2))
    return medians, out


def stride_train_speed(binary, updates, repo):
    """Env steps/s of `stride train` (default preset) over `updates` updates, and its line."""
    steps = updates * 32 * 2048
    name = f"bench-compare-{int(time.time())}"
    proc = subprocess.run(
        [binary, "train", "--total-steps", str(steps), "--seed", "1", "--name", name],
        cwd=repo,
        capture_output=True,
        text=True,
    )
    text = proc.stdout + proc.stderr
    m = re.search(r"(\d+) env steps trained in ([\d.]+) s = (\d+) steps/s", text)
    if proc.returncode != 0 or not m:
        sys.exit(f"stride train failed or printed no time split:\n{text[-2000:]}")
    return float(m.group(3)), m.group(0)


def sb3_speed(preset, updates, threads, seed):
    """Env steps/s of SB3 PPO over `updates` rollout + update cycles with `preset`."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(threads)
    if preset == "sb3":
        n_envs, kwargs = 8, dict(n_steps=2048, batch_size=256, n_epochs=10)
        venv = make_vec_env("BipedalWalker-v3", n_envs=n_envs, seed=seed)
    else:
        n_envs = 32
        kwargs = dict(
            n_steps=2048,
            batch_size=64,
            n_epochs=10,
            gamma=0.999,
            gae_lambda=0.95,
            learning_rate=3e-4,
            clip_range=0.18,
            ent_coef=0.0,
        )
        venv = VecNormalize(
            make_vec_env("BipedalWalker-v3", n_envs=n_envs, seed=seed), gamma=0.999
        )
    model = PPO("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kwargs)
    steps = updates * n_envs * kwargs["n_steps"]
    start = time.perf_counter()
    model.learn(total_timesteps=steps)
    return steps / (time.perf_counter() - start)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env-steps", type=int, default=50_000, help="steps per env-speed run")
    p.add_argument("--runs", type=int, default=3, help="env-speed runs (median)")
    p.add_argument("--sb3-updates", type=int, default=2, help="SB3 rollout+update cycles")
    p.add_argument("--stride-updates", type=int, default=10, help="stride train updates")
    p.add_argument("--torch-threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="also write the figures to this JSON file")
    args = p.parse_args()
    repo = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

    import stable_baselines3
    import torch

    result = {
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
        "versions": {
            "gymnasium": gym.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "numpy": np.__version__,
        },
    }
    binary = stride_bin(repo)
    env = {}
    for env_id in ["BipedalWalker-v3", "BipedalWalkerHardcore-v3"]:
        median, rates = gym_env_speed(env_id, args.env_steps, args.runs, args.seed)
        env[env_id] = {"gymnasium": median, "gymnasium_runs": rates}
        print(f"gymnasium env {env_id:26} {median:9.0f} steps/s (runs: "
              + ", ".join(f"{r:.0f}" for r in rates) + ")", flush=True)
    medians, raw = stride_env_speed(binary, 4 * args.env_steps, args.runs)
    for env_id, v in env.items():
        v["stride"] = medians[env_id]
        v["ratio"] = medians[env_id] / v["gymnasium"]
        print(f"stride env    {env_id:26} {v['stride']:9.0f} steps/s = "
              f"{v['ratio']:.1f}x Gymnasium", flush=True)
    result["env"] = env
    result["stride_bench_env_output"] = raw

    train = {}
    for preset in ["sb3", "stride"]:
        train[f"sb3_{preset}_preset"] = sb3_speed(
            preset, args.sb3_updates, args.torch_threads, args.seed
        )
        print(f"SB3 PPO, {preset} preset: {train[f'sb3_{preset}_preset']:9.0f} env steps/s",
              flush=True)
    train["stride"], line = stride_train_speed(binary, args.stride_updates, repo)
    train["stride_time_split"] = line
    train["ratio_same_preset"] = train["stride"] / train["sb3_stride_preset"]
    train["ratio_sb3_settings"] = train["stride"] / train["sb3_sb3_preset"]
    print(f"stride train, default preset: {train['stride']:9.0f} env steps/s = "
          f"{train['ratio_same_preset']:.1f}x SB3 with the same preset, "
          f"{train['ratio_sb3_settings']:.1f}x SB3 with its usual settings", flush=True)
    result["train"] = train
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
            f.write("\n")


if __name__ == "__main__":
    main()
