"""stride's vectorised env as a Stable-Baselines3 VecEnv, through `tools/examples/env_pipe.rs`
(its doc comment gives the protocol), so that SB3 trains on stride's env exactly as it trains on
Gymnasium's: the cross check that separates the env from the learner.

Build the pipe first: `cargo build --release -p stride-tools --example env_pipe`.
"""

import os
import struct
import subprocess

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

DEFAULT_PIPE = os.path.join("target", "release", "examples", "env_pipe")


class StrideVecEnv(VecEnv):
    """`num_envs` copies of a stride env in one `env_pipe` process. Copies reset themselves at
    an episode's end, with the next seed of their stream, and report the final observation
    in `infos[k]["terminal_observation"]` and a time limit in `"TimeLimit.truncated"`, as
    SB3's own VecEnvs do. Wrap in `VecMonitor` for episode returns."""

    def __init__(self, env_id, num_envs, seed, pipe=DEFAULT_PIPE):
        if not os.path.exists(pipe):
            raise SystemExit(
                f"{pipe} not found: cargo build --release -p stride-tools --example env_pipe"
            )
        self._proc = subprocess.Popen(
            [pipe, "--env", env_id, "--num-envs", str(num_envs), "--seed", str(seed)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
        )
        n, d, a = struct.unpack("<3I", self._read(12))
        if n != num_envs:
            raise RuntimeError(f"env_pipe started {n} copies, not {num_envs}")
        self._d, self._a = d, a
        self._first_obs = self._floats(n * d).reshape(n, d)
        self._actions = None
        obs_space = spaces.Box(-np.inf, np.inf, (d,), np.float32)
        act_space = spaces.Box(-1.0, 1.0, (a,), np.float32)
        super().__init__(num_envs, obs_space, act_space)

    def _read(self, size):
        data = self._proc.stdout.read(size)
        if len(data) != size:
            raise RuntimeError(f"env_pipe ended (exit code {self._proc.poll()})")
        return data

    def _floats(self, count):
        return np.frombuffer(self._read(4 * count), dtype="<f4").astype(np.float32)

    def reset(self):
        # The copies run their episodes through; the first reset hands out the first
        # observations, later ones only the current ones (SB3 resets once, at the start).
        obs, self._first_obs = self._first_obs, None
        if obs is None:
            raise RuntimeError("StrideVecEnv resets only once, at the start")
        return obs.copy()

    def step_async(self, actions):
        self._actions = np.asarray(actions, dtype="<f4").reshape(self.num_envs, self._a)

    def step_wait(self):
        self._proc.stdin.write(self._actions.tobytes())
        self._proc.stdin.flush()
        d = self._d
        rows = self._floats(self.num_envs * (2 * d + 3)).reshape(self.num_envs, 2 * d + 3)
        obs = rows[:, :d].copy()
        rewards = rows[:, 2 * d].copy()
        terminated = rows[:, 2 * d + 1] > 0.5
        truncated = rows[:, 2 * d + 2] > 0.5
        dones = terminated | truncated
        infos = []
        for k in range(self.num_envs):
            info = {}
            if dones[k]:
                info["terminal_observation"] = rows[k, d : 2 * d].copy()
                info["TimeLimit.truncated"] = bool(truncated[k] and not terminated[k])
            infos.append(info)
        return obs, rewards, dones, infos

    def close(self):
        if self._proc.poll() is None:
            self._proc.stdin.close()
            self._proc.wait()

    def get_attr(self, attr_name, indices=None):
        if attr_name == "render_mode":
            return [None for _ in self._indices(indices)]
        raise AttributeError(f"StrideVecEnv has no attribute {attr_name!r}")

    def set_attr(self, attr_name, value, indices=None):
        raise AttributeError(f"StrideVecEnv cannot set {attr_name!r}")

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise AttributeError(f"StrideVecEnv has no method {method_name!r}")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._indices(indices)]

    def _indices(self, indices):
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices
