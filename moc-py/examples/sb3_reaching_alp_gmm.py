"""Stable-Baselines3 PPO on moc's trifinger/reaching, each episode's goals set by moc's ALP-GMM
teacher (the teacher runs in Rust; SB3 and PyTorch do the learning).

    python moc-py/examples/sb3_reaching_alp_gmm.py [--steps 50000] [--seed 0] [--teacher alp-gmm]

`--teacher none` trains on the env's own goal distribution instead (the baseline). Before and
after training, the policy is evaluated deterministically on 20 episodes of the env's own goal
distribution; the last line is JSON. Needs stable-baselines3 and torch (not in CI); see
docs/python.md for the numbers it gave.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

import moc

ENV = "trifinger/reaching"


def evaluate(model, episodes: int = 20, seed: int = 10_000) -> dict:
    """Mean return and final fractional success on the env's own goals."""
    env = moc.make(ENV)
    returns, successes = [], []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            total += reward
            done = terminated or truncated
        returns.append(total)
        successes.append(info["fractional_success"])
    return {"mean_return": float(np.mean(returns)),
            "mean_final_fractional_success": float(np.mean(successes))}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, default=4)
    p.add_argument("--teacher", default="alp-gmm", help="a moc teacher, or `none`")
    args = p.parse_args()

    # One teacher shared by all copies: it sees every episode of every copy.
    teacher = None
    if args.teacher != "none":
        teacher = moc.teacher(args.teacher, env=moc.make(ENV), seed=args.seed)

    def make_env():
        env = moc.make(ENV)
        if teacher is not None:
            env = moc.TeacherWrapper(env, teacher)
        return Monitor(env, info_keywords=("fractional_success",))

    venv = DummyVecEnv([make_env for _ in range(args.n_envs)])
    model = PPO("MlpPolicy", venv, n_steps=512, batch_size=64, seed=args.seed, verbose=0)
    before = evaluate(model)
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    wall = time.perf_counter() - start
    after = evaluate(model)
    episodes = [ep for env in venv.envs for ep in env.get_episode_rewards()]
    result = {
        "env": ENV, "teacher": args.teacher, "steps": args.steps, "seed": args.seed,
        "wall_seconds": round(wall, 1), "env_steps_per_second": round(args.steps / wall, 1),
        "training_episodes": len(episodes),
        "last_100_training_return": float(np.mean(episodes[-100:])) if episodes else None,
        "before": before, "after": after,
    }
    print(f"{args.teacher}: {args.steps} steps in {wall:.0f} s; eval on the env's goals: "
          f"return {before['mean_return']:.2f} -> {after['mean_return']:.2f}, final fractional "
          f"success {before['mean_final_fractional_success']:.3f} -> "
          f"{after['mean_final_fractional_success']:.3f}")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
