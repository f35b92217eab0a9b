"""Stable-Baselines3's PPO with the values of a stride preset, for the reference tools that
train or record it (sb3_train.py, record_sb3_update.py).

The preset's values are read from its TOML (rollout, epochs, minibatch, gamma, lambda,
learning rate, clip, loss weights, gradient clip, Adam eps, initial log-std, hidden sizes,
VecNormalize on observations and rewards with its clips and eps); everything else is SB3's
default for "MlpPolicy" (tanh, orthogonal initialisation, separate actor and critic
networks), which stride's policy follows too.
"""

import sys
import tomllib


def load(path):
    """The preset at `path`, refusing the options these tools do not reproduce."""
    with open(path, "rb") as f:
        cfg = tomllib.load(f)
    ppo = cfg["ppo"]
    for key in ("anneal_lr", "anneal_clip_range"):
        if ppo.get(key, False):
            sys.exit(f"{path}: ppo.{key} = true is not supported here")
    if "target_kl" in ppo or "clip_range_vf" in ppo:
        sys.exit(f"{path}: target_kl / clip_range_vf are not supported here")
    return cfg


def vec_normalize(envs, cfg, cls=None):
    """`envs` wrapped in `cls` (SB3's VecNormalize or a subclass) with the preset's values."""
    from stable_baselines3.common.vec_env import VecNormalize

    norm = cfg["normalize"]
    return (cls or VecNormalize)(
        envs,
        norm_obs=norm["obs"],
        norm_reward=norm["reward"],
        clip_obs=norm["clip_obs"],
        clip_reward=norm["clip_reward"],
        gamma=cfg["ppo"]["gamma"],
        epsilon=norm["epsilon"],
    )


def ppo(venv, cfg, seed, n_steps=None):
    """SB3's PPO on `venv` with the preset's values (`n_steps` overrides its rollout), on the
    CPU."""
    from stable_baselines3 import PPO

    p, pol = cfg["ppo"], cfg["policy"]
    hidden = list(pol["hidden_sizes"])
    return PPO(
        "MlpPolicy",
        venv,
        n_steps=n_steps or cfg["num_steps"],
        batch_size=p["minibatch_size"],
        n_epochs=p["n_epochs"],
        gamma=p["gamma"],
        gae_lambda=p["gae_lambda"],
        learning_rate=p["learning_rate"],
        clip_range=p["clip_range"],
        normalize_advantage=p["normalize_advantage"],
        ent_coef=p["ent_coef"],
        vf_coef=p["vf_coef"],
        max_grad_norm=p["max_grad_norm"],
        policy_kwargs=dict(
            log_std_init=pol["log_std_init"],
            net_arch=dict(pi=hidden, vf=hidden),
            optimizer_kwargs=dict(eps=p["adam_eps"]),
        ),
        seed=seed,
        device="cpu",
        verbose=0,
    )
