#!/usr/bin/env python3
"""Train Stable-Baselines3's PPO on BipedalWalker-v3 with stride's v3 preset, and log the
policy's exploration noise and training return after every rollout.

The reference for questions about stride's own training (docs/results/sb3-reference/): does
PPO's learned, state-independent log-std grow again once a run walks, and why does SB3 with
the same values learn differently from stride? The preset's values are read from
deploy/configs/bipedal-walker.toml as sb3_preset.py says. --env-impl stride trains on stride's
env instead of Gymnasium's; --obs-norm per-rollout normalises observations as stride's
pipeline does.

One CSV row per update, written as it goes (the file is complete up to the last update if
the run is cut off): env steps, the mean raw return and length of the last 100 finished
episodes (stride's `updates.csv` `mean_return` is the same statistic), the policy's entropy
(of the diagonal Gaussian, in nats, as stride logs it) and each joint's sigma, all of the
policy that acted in the rollout; then the terms of the update that trained on it, under
stride's `updates.csv` names (see TRAIN_COLUMNS), and the mean gradient norm before clipping.

Usage (from the repository root, with the venv of requirements-bench.txt):
    python tools/gym-reference/sb3_train.py --seed 1 --out docs/results/sb3-reference/seed1.csv
"""

import argparse
import csv
import math
import os
import time

import sb3_preset

# The update's terms as SB3 logs them, under stride's updates.csv names: (column, (SB3 key,
# sign)). SB3's `approx_kl` is the mean over the last epoch's minibatches only, stride's over
# all of them; the others are means over every minibatch in both.
TRAIN_COLUMNS = [
    ("policy_loss", ("train/policy_gradient_loss", 1.0)),
    ("value_loss", ("train/value_loss", 1.0)),
    ("train_entropy", ("train/entropy_loss", -1.0)),
    ("approx_kl", ("train/approx_kl", 1.0)),
    ("clipfrac", ("train/clip_fraction", 1.0)),
    ("explained_variance", ("train/explained_variance", 1.0)),
]


def per_rollout_vec_normalize():
    """VecNormalize that normalises observations with the statistics frozen at the last
    `freeze()` while its running statistics take in every observation as usual. The first
    freeze holds empty statistics (mean 0, variance 1), as stride's first policy version
    publishes, rather than those of the reset observations alone; with `only_first`, later
    freezes unfreeze (live statistics from the second rollout on)."""
    import copy

    from stable_baselines3.common.running_mean_std import RunningMeanStd
    from stable_baselines3.common.vec_env import VecNormalize

    class PerRollout(VecNormalize):
        frozen = None
        rollouts = 0
        only_first = False

        def freeze(self):
            self.rollouts += 1
            if self.rollouts == 1:
                self.frozen = RunningMeanStd(shape=self.obs_rms.mean.shape)
            elif self.only_first:
                self.frozen = None
            else:
                self.frozen = copy.deepcopy(self.obs_rms)

        def normalize_obs(self, obs):
            if self.frozen is None:
                return super().normalize_obs(obs)
            live, self.obs_rms = self.obs_rms, self.frozen
            try:
                return super().normalize_obs(obs)
            finally:
                self.obs_rms = live

    return PerRollout


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--out", required=True, help="CSV file to write")
    p.add_argument(
        "--config",
        default="deploy/configs/bipedal-walker.toml",
        help="stride preset to take the values from",
    )
    p.add_argument("--total-steps", type=int, help="default: the preset's total_timesteps")
    p.add_argument("--torch-threads", type=int, default=1)
    p.add_argument(
        "--obs-norm",
        choices=["live", "per-rollout", "first-rollout"],
        default="live",
        help="live: VecNormalize's observation statistics as they are at each step (SB3); "
        "per-rollout: those of the rollout's start for the whole rollout, still taking in "
        "every observation (stride's actors act on the statistics published with the "
        "policy), and empty ones (mean 0, variance 1) for the first rollout, as stride's "
        "first version has; first-rollout: empty ones for the first rollout, live after it",
    )
    p.add_argument(
        "--env-impl",
        choices=["gymnasium", "stride"],
        default="gymnasium",
        help="whose env SB3 trains on: Gymnasium's, or stride's through env_pipe "
        "(stride_vec_env.py; build it with cargo build --release -p stride-tools "
        "--example env_pipe)",
    )
    args = p.parse_args()

    cfg = sb3_preset.load(args.config)

    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(args.torch_threads)
    if args.env_impl == "stride":
        from stable_baselines3.common.vec_env import VecMonitor
        from stride_vec_env import StrideVecEnv

        envs = VecMonitor(StrideVecEnv(cfg["env_id"], cfg["num_envs"], args.seed))
    else:
        envs = make_vec_env(cfg["env_id"], n_envs=cfg["num_envs"], seed=args.seed)
    per_rollout = args.obs_norm != "live"
    venv = sb3_preset.vec_normalize(
        envs, cfg, per_rollout_vec_normalize() if per_rollout else None
    )
    if per_rollout:
        venv.only_first = args.obs_norm == "first-rollout"
    model = sb3_preset.ppo(venv, cfg, args.seed)

    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    out = open(args.out, "w", newline="")
    writer = csv.writer(out)
    act_dim = venv.action_space.shape[0]
    writer.writerow(
        ["update", "env_steps", "wall_s", "mean_return", "mean_length", "entropy"]
        + [f"sigma{j}" for j in range(act_dim)]
        + [name for name, _ in TRAIN_COLUMNS]
        + ["grad_norm"]
    )
    start = time.perf_counter()

    # The global gradient norm before clipping, which SB3 computes but does not log: the
    # mean over the update's minibatches, as stride's updates.csv `grad_norm`.
    norms = []
    clip_grad_norm = torch.nn.utils.clip_grad_norm_

    def recording_clip(*a, **kw):
        norm = clip_grad_norm(*a, **kw)
        norms.append(float(norm))
        return norm

    torch.nn.utils.clip_grad_norm_ = recording_clip
    row = []

    class Log(BaseCallback):
        def __init__(self):
            super().__init__()
            self.update = 0

        def _on_step(self):
            return True

        def _on_rollout_start(self):
            if per_rollout:
                venv.freeze()
                # The rollout's first observation, normalised as its others will be.
                self.model._last_obs = venv.normalize_obs(venv.get_original_obs())

        def _on_rollout_end(self):
            # Called after each rollout, before the update trained on it: the policy that
            # acted, as stride's updates.csv logs it; the update's own terms follow it.
            self.update += 1
            log_std = self.model.policy.log_std.detach().cpu().numpy()
            entropy = float(sum(0.5 + 0.5 * math.log(2 * math.pi) + s for s in log_std))
            eps = list(self.model.ep_info_buffer)
            ret = sum(e["r"] for e in eps) / len(eps) if eps else float("nan")
            length = sum(e["l"] for e in eps) / len(eps) if eps else float("nan")
            row[:] = [
                self.update,
                self.num_timesteps,
                f"{time.perf_counter() - start:.1f}",
                f"{ret:.2f}",
                f"{length:.1f}",
                f"{entropy:.4f}",
            ] + [f"{math.exp(s):.4f}" for s in log_std]

    train = model.train

    def train_and_log():
        norms.clear()
        train()
        logged = model.logger.name_to_value
        terms = [f"{sign * logged[key]:.6g}" for (_, (key, sign)) in TRAIN_COLUMNS]
        writer.writerow(row + terms + [f"{sum(norms) / max(len(norms), 1):.6g}"])
        out.flush()

    model.train = train_and_log

    total = args.total_steps or cfg["total_timesteps"]
    model.learn(total_timesteps=total, callback=Log())
    out.close()
    print(f"{total} env steps in {time.perf_counter() - start:.0f} s; log in {args.out}")


if __name__ == "__main__":
    main()
