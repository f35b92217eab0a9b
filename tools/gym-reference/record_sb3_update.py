#!/usr/bin/env python3
"""Record Stable-Baselines3's PPO updates on BipedalWalker-v3 rollouts, for stride's learner to
be checked against: every input of each update and the parameters it produced.

Two updates of SB3 2.9.2's PPO with the v3 preset's values (deploy/configs/bipedal-walker.toml)
except for the rollout's size, which is kept small (4 envs x 128 steps, so 8 minibatches of 64
per epoch, 80 Adam steps per update) for the data to stay small. For each update the file holds
the rollout buffer as SB3 collected it (the normalised observations the policy saw, the raw
Gaussian samples, their log-probs and values, the normalised rewards, episode starts, and the
last values and dones GAE was closed with), SB3's advantages and returns, the minibatch order
of every epoch, the parameters before and after, and the update's logged terms.

stride's tests (learner/src/ppo/sb3_reference_tests.rs) rebuild each batch from these arrays, run
stride's GAE and PPO update on it in the same minibatch order, and compare. The output is
deterministic on one machine (torch on the CPU, one thread).

Usage (from the repository root, with the venv of requirements-bench.txt):
    python tools/gym-reference/record_sb3_update.py --out learner/data/sb3-reference/ppo_updates.json
"""

import argparse
import json
import os

import numpy as np
import sb3_preset

N_ENVS = 4
N_STEPS = 128
UPDATES = 2

# SB3's parameter names -> stride's (common/src/policy/layout.rs): both store a weight as
# [out, in], row-major.
NAMES = {
    "mlp_extractor.policy_net.0.weight": "actor.0.weight",
    "mlp_extractor.policy_net.0.bias": "actor.0.bias",
    "mlp_extractor.policy_net.2.weight": "actor.1.weight",
    "mlp_extractor.policy_net.2.bias": "actor.1.bias",
    "action_net.weight": "actor.2.weight",
    "action_net.bias": "actor.2.bias",
    "log_std": "actor.log_std",
    "mlp_extractor.value_net.0.weight": "critic.0.weight",
    "mlp_extractor.value_net.0.bias": "critic.0.bias",
    "mlp_extractor.value_net.2.weight": "critic.1.weight",
    "mlp_extractor.value_net.2.bias": "critic.1.bias",
    "value_net.weight": "critic.2.weight",
    "value_net.bias": "critic.2.bias",
}


def floats(a):
    """A float32 array as a flat list of the shortest decimals that read back to the same
    float32 values."""
    a = np.asarray(a, dtype=np.float32).ravel()
    return [float(np.format_float_positional(x, unique=True, trim="-")) for x in a]


def params(policy):
    state = policy.state_dict()
    if set(state) != set(NAMES):
        raise SystemExit(f"unexpected SB3 parameters: {sorted(state)}")
    return {NAMES[k]: floats(v.detach().cpu().numpy()) for k, v in state.items()}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--config", default="deploy/configs/bipedal-walker.toml")
    args = p.parse_args()

    cfg = sb3_preset.load(args.config)

    import stable_baselines3
    import torch
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    venv = sb3_preset.vec_normalize(
        make_vec_env(cfg["env_id"], n_envs=N_ENVS, seed=args.seed), cfg
    )
    model = sb3_preset.ppo(venv, cfg, args.seed, n_steps=N_STEPS)

    buffer = model.rollout_buffer
    closing = {}
    compute = buffer.compute_returns_and_advantage

    def recording_compute(last_values, dones):
        closing["last_values"] = floats(last_values.detach().cpu().numpy().ravel())
        closing["dones"] = [bool(d) for d in np.asarray(dones).ravel()]
        return compute(last_values=last_values, dones=dones)

    buffer.compute_returns_and_advantage = recording_compute

    orders = []
    permutation = np.random.permutation

    def recording_permutation(n):
        order = permutation(n)
        orders.append([int(i) for i in order])
        return order

    updates = []
    train = model.train

    def recording_train():
        # The buffer's arrays are (n_steps, n_envs, ...) until the first minibatch is drawn,
        # which flattens them env-major (index env * n_steps + step): the orders index that.
        record = {
            "params_before": params(model.policy),
            "observations": floats(buffer.observations),
            "actions": floats(buffer.actions),
            "log_probs": floats(buffer.log_probs),
            "values": floats(buffer.values),
            "rewards": floats(buffer.rewards),
            "episode_starts": [bool(s) for s in buffer.episode_starts.ravel()],
            "last_values": closing["last_values"],
            "dones": closing["dones"],
            "advantages": floats(buffer.advantages),
            "returns": floats(buffer.returns),
        }
        orders.clear()
        np.random.permutation = recording_permutation
        try:
            train()
        finally:
            np.random.permutation = permutation
        logged = model.logger.name_to_value
        record["orders"] = list(orders)
        record["params_after"] = params(model.policy)
        record["logged"] = {
            k.removeprefix("train/"): float(v)
            for k, v in logged.items()
            if k.startswith("train/") and k != "train/n_updates"
        }
        updates.append(record)

    model.train = recording_train
    model.learn(total_timesteps=UPDATES * N_ENVS * N_STEPS)
    assert len(updates) == UPDATES, len(updates)

    out = {
        "about": "SB3 PPO updates on BipedalWalker-v3 rollouts: recorded by "
        "tools/gym-reference/record_sb3_update.py",
        "versions": {
            "stable_baselines3": stable_baselines3.__version__,
            "torch": torch.__version__,
            "numpy": np.__version__,
        },
        "seed": args.seed,
        "num_envs": N_ENVS,
        "num_steps": N_STEPS,
        "obs_dim": int(venv.observation_space.shape[0]),
        "act_dim": int(venv.action_space.shape[0]),
        "hidden_sizes": list(cfg["policy"]["hidden_sizes"]),
        "ppo": {k: cfg["ppo"][k] for k in sorted(cfg["ppo"])},
        "updates": updates,
    }
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, separators=(",", ":"))
        f.write("\n")
    print(f"{UPDATES} updates of {N_ENVS * N_STEPS} samples -> {args.out}")


if __name__ == "__main__":
    main()
