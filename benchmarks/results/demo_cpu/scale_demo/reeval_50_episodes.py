"""Final actors of demo runs re-evaluated on the same 50 seeded episodes (a diagnostic).

    python benchmarks/results/demo_cpu/scale_demo/reeval_50_episodes.py RUN_DIR [RUN_DIR ...]

Episode ``i`` of every run resets Pendulum-v1 with seed ``100_000 + i``; the deterministic
actor of ``RUN_DIR/checkpoint.pt``; prints the 50-episode mean, its standard error and the
means of the five blocks of 10 episodes (what one 10-episode evaluation could have drawn).
"""

from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

sys.path.insert(0, str(Path(__file__).resolve().parents[4] / "recipes"))
from run_files import load_checkpoint  # noqa: E402
from utils import make_env, make_sac  # noqa: E402

EPISODES, FIRST_SEED = 50, 100_000


def main() -> None:
    torch.set_num_threads(1)
    for run_dir in map(Path, sys.argv[1:]):
        ckpt = load_checkpoint(run_dir / "checkpoint.pt")
        cfg = OmegaConf.create(ckpt["config"])
        cpu = torch.device("cpu")
        actor, loss, _, _ = make_sac(cfg, make_env(cfg, seed=0, device=cpu), cpu)
        loss.load_state_dict(ckpt["sac"])
        env, returns = gym.make(cfg.task.env_id), []
        for episode in range(EPISODES):
            obs, _ = env.reset(seed=FIRST_SEED + episode)
            total, done = 0.0, False
            while not done:
                td = TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)[None]})
                td.batch_size = [1]
                with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
                    action = actor(td)["action"][0].numpy()
                obs, reward, terminated, truncated, _ = env.step(action)
                total, done = total + reward, terminated or truncated
            returns.append(total)
        r = np.array(returns)
        blocks = [round(float(r[i : i + 10].mean()), 1) for i in range(0, EPISODES, 10)]
        print(
            f"{run_dir}: recipe's final eval {ckpt['progress']['eval_returns'][-1]:.1f}, "
            f"{EPISODES}-episode mean {r.mean():.1f} (s.e. {r.std() / np.sqrt(EPISODES):.1f}), "
            f"10-episode blocks {blocks}"
        )


if __name__ == "__main__":
    main()
