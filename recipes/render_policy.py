"""Render a trained run's deterministic policy: a GIF, a PNG strip and (Leg2R) the foot path
and the foot error over the episode.

    python recipes/render_policy.py runs/leg2r/leg2r/demorl/seed0 -o benchmarks/results/leg2r

Reads ``<run_dir>/checkpoint.pt`` (its config and SAC weights), plays one
episode of the task with ``render_mode="rgb_array"`` and writes
``<out>/<task>_<preset>.gif`` (every ``--every``-th step), a strip of
``--strip`` frames spread over the episode, and for Leg2R a plot of the foot
path against the desired ellipse and of the foot error over the episode, read
from the observations. Prints the episode's return and mean per-step reward.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from PIL import Image  # noqa: E402
from run_files import load_trained_actor  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402


def play(
    cfg, actor, *, every: int, seed: int, env_kwargs: dict | None = None
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """One deterministic episode; frames every ``every`` steps, all observations, rewards.

    ``env_kwargs`` update the run's own (``task.env_kwargs``): e.g. a policy trained on
    slopes shown on flat ground.
    """
    env = gym.make(
        cfg.task.env_id,
        render_mode="rgb_array",
        max_episode_steps=cfg.task.max_episode_steps,
        **{**dict(cfg.task.get("env_kwargs", {}) or {}), **(env_kwargs or {})},
    )
    obs, _ = env.reset(seed=seed)
    frames, observations, rewards = [env.render()], [obs], []
    done, step = False, 0
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        while not done:
            td = actor(TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)}))
            obs, reward, terminated, truncated, _ = env.step(td["action"].numpy())
            observations.append(obs)
            rewards.append(reward)
            done = terminated or truncated
            step += 1
            if step % every == 0:
                frames.append(env.render())
    env.close()
    return frames, np.stack(observations), np.asarray(rewards)


def save_strip(frames: list[np.ndarray], count: int, path: Path) -> None:
    picks = np.linspace(0, len(frames) - 1, count).round().astype(int)
    Image.fromarray(np.concatenate([frames[i] for i in picks], axis=1)).save(path)


def save_gif(frames: list[np.ndarray], fps: float, path: Path) -> None:
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


def save_foot_path(observations: np.ndarray, title: str, path: Path) -> None:
    """Leg2R's observation holds the foot position (4:6) and the desired one (8:10), in m."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4))
    ax.plot(*observations[:, 8:10].T * 100, "--", color="tab:green", label="desired")
    ax.plot(*observations[:, 4:6].T * 100, color="tab:blue", alpha=0.8, label="foot")
    ax.set(xlabel="x (cm)", ylabel="z (cm)", title=title, aspect="equal")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def save_tracking_error(observations: np.ndarray, rate: float, title: str, path: Path) -> None:
    """Leg2R's foot error |p - p_d| (cm) against time over the episode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    error = 100 * np.linalg.norm(observations[:, 4:6] - observations[:, 8:10], axis=-1)
    fig, ax = plt.subplots(figsize=(6, 2.6))
    ax.plot(np.arange(len(error)) / rate, error, lw=0.8)
    ax.set(
        xlabel="time (s)", ylabel="foot error (cm)", title=f"{title}: mean {error.mean():.2f} cm"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def json_object(text: str) -> dict:
    """``--env-kwargs``: a JSON object, or one clear error."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"not JSON ({err}): {text!r}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"a JSON object {{key: value}} is needed; got {text!r}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("-o", "--out", type=Path, default=None, help="default: the run dir")
    parser.add_argument("--every", type=int, default=10, help="render every N env steps")
    parser.add_argument("--strip", type=int, default=6, help="frames in the PNG strip")
    parser.add_argument("--seed", type=int, default=12345)
    parser.add_argument(
        "--env-kwargs",
        type=json_object,
        default={},
        help='JSON object updating the run\'s env kwargs, e.g. \'{"terrain": "flat"}\'',
    )
    args = parser.parse_args()
    actor, cfg, ckpt = load_trained_actor(args.run_dir)
    frames, observations, rewards = play(
        cfg, actor, every=args.every, seed=args.seed, env_kwargs=args.env_kwargs
    )
    out = args.out or args.run_dir
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{cfg.task.name}_{cfg.preset.name}"
    env_fps = gym.make(cfg.task.env_id).metadata.get("render_fps", 50)
    save_gif(frames, min(env_fps / args.every, 50.0), out / f"{stem}.gif")
    save_strip(frames, args.strip, out / f"{stem}_strip.png")
    written = [out / f"{stem}.gif", out / f"{stem}_strip.png"]
    if "/Leg2R-v" in cfg.task.env_id:
        title = f"{cfg.preset.name}, {ckpt['progress']['env_steps']} env steps"
        save_foot_path(observations, title, out / f"{stem}_foot_path.png")
        kwargs = dict(cfg.task.get("env_kwargs") or {})
        rate = gym.make(cfg.task.env_id, **kwargs).unwrapped.control_rate
        save_tracking_error(observations, rate, title, out / f"{stem}_tracking_error.png")
        written += [out / f"{stem}_foot_path.png", out / f"{stem}_tracking_error.png"]
    print(
        f"episode return {rewards.sum():.1f} over {len(rewards)} steps "
        f"(mean reward {rewards.mean():.3f}); wrote {', '.join(map(str, written))}"
    )


if __name__ == "__main__":
    main()
