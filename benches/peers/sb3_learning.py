"""Stable-Baselines3's PPO on a moc env (through moc-py), with the settings and evaluation
protocol `moc bench ppo-learning --peer` gives moc's side: the peer half of that benchmark.

Usage: benches/peers/run.sh sb3_learning.py SPEC.json   (needs `moc` importable: PYTHONPATH)

SPEC.json, written by `moc bench ppo-learning`: `env` (name), `env_config` (fields), `agent`
(moc's `ppo` config: every SB3 setting named), `seed`, `n_envs`, `budget` (env steps, all
copies), `eval_every`, and `evaluations`: per evaluation index, the episodes moc's evaluation
runs (`reset_seed`, `goal`, `initial_state`), so both sides are evaluated on the same episodes:
deterministic policy, one evaluation at env step 0, one after every update that crosses a
multiple of `eval_every`, one at the end. Prints one JSON line: the curve as rows
`[env_steps, mean_episode_reward, fractional_success, success_rate]` and the wall time.
"""

import json
import sys
import time

import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv
from torch import nn

import moc

torch.set_num_threads(1)

# moc's names that are SB3's PPO arguments, and those of SB3's MlpPolicy (policy_kwargs).
PPO_KEYS = ("learning_rate", "n_steps", "batch_size", "n_epochs", "gamma", "gae_lambda",
            "clip_range", "ent_coef", "vf_coef", "max_grad_norm", "normalize_advantage")
POLICY_KEYS = ("net_arch", "activation", "log_std_init", "ortho_init")
# moc's own: the Q head SB3 has not (its own gradient clip: it never changes the policy's and
# value's steps) and the preset the fields came from.
MOC_ONLY = ("type", "preset", "q_coef")
ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU}


def sb3_arguments(agent: dict) -> tuple[dict, dict]:
    unknown = sorted(set(agent) - set(PPO_KEYS) - set(POLICY_KEYS) - set(MOC_ONLY))
    if unknown:
        sys.exit(f"sb3_learning.py: agent field `{unknown[0]}` has no SB3 counterpart")
    ppo = {k: agent[k] for k in PPO_KEYS}
    policy = {
        "net_arch": dict(pi=list(agent["net_arch"]), vf=list(agent["net_arch"])),
        "activation_fn": ACTIVATIONS[agent["activation"]],
        "log_std_init": agent["log_std_init"],
        "ortho_init": agent["ortho_init"],
    }
    return ppo, policy


def evaluate(model, env, episodes: list) -> tuple[float, float, float]:
    """moc's evaluation: deterministic actions, each episode on its reset seed and task."""
    max_len = 2 * env.episode_length + 10
    returns, fractions, solved = [], [], []
    for ep in episodes:
        task = {k: ep[k] for k in ("goal", "initial_state") if ep.get(k) is not None}
        obs, _ = env.reset(seed=ep["reset_seed"], options={"task": task})
        total, info = 0.0, {"fractional_success": 0.0, "success": False}
        for _ in range(max_len):
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += float(np.float32(reward))
            if terminated or truncated:
                break
        returns.append(total)
        fractions.append(float(info["fractional_success"]))
        solved.append(float(bool(info["success"])))
    return float(np.mean(returns)), float(np.mean(fractions)), float(np.mean(solved))


class Evaluations(BaseCallback):
    """An evaluation after every update that crosses a multiple of `every` (SB3 starts the
    next rollout right after an update: that is where moc evaluates)."""

    def __init__(self, env, evaluations: list, every: int, curve: list):
        super().__init__()
        self.eval_env, self.evaluations, self.every, self.curve = env, evaluations, every, curve
        self.before = 0

    def run(self, steps: int) -> None:
        index = len(self.curve)
        if index >= len(self.evaluations):
            sys.exit(f"sb3_learning.py: evaluation {index} not in the spec's list")
        self.curve.append([steps, *evaluate(self.model, self.eval_env, self.evaluations[index])])

    def _on_rollout_start(self) -> None:
        now = self.num_timesteps
        if self.every > 0 and self.before // self.every != now // self.every:
            self.run(now)
        self.before = now

    def _on_step(self) -> bool:
        return True


def main() -> None:
    if len(sys.argv) != 2:
        sys.exit("usage: sb3_learning.py SPEC.json")
    with open(sys.argv[1]) as f:
        spec = json.load(f)
    ppo, policy = sb3_arguments(spec["agent"])

    def make():
        return moc.make(spec["env"], **spec["env_config"])

    venv = DummyVecEnv([make for _ in range(spec["n_envs"])])
    model = PPO("MlpPolicy", venv, policy_kwargs=policy, seed=spec["seed"], device="cpu",
                verbose=0, **ppo)
    curve: list = []
    callback = Evaluations(make(), spec["evaluations"], spec["eval_every"], curve)
    callback.init_callback(model)
    if spec["eval_every"] > 0:
        callback.run(0)
    start = time.perf_counter()
    model.learn(total_timesteps=spec["budget"], callback=callback)
    wall = time.perf_counter() - start
    if not curve or curve[-1][0] != model.num_timesteps:
        callback.run(model.num_timesteps)
    print(json.dumps({"curve": curve, "wall_seconds": wall,
                      "sb3_version": stable_baselines3.__version__}))


if __name__ == "__main__":
    main()
