"""Real-environment transitions with random actions (seed data, tests, benchmarks)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, GymEnv
from torchrl.envs.utils import RandomPolicy

from torchrl_demorl.validation import check_int


def random_transitions(
    env: str | EnvBase,
    num_steps: int,
    *,
    seed: int = 0,
    device: torch.device | str = "cpu",
) -> TensorDictBase:
    """``num_steps`` transitions of ``env`` under uniformly random actions.

    Episodes that end (terminated or truncated) are reset and continued, so
    the result is a flat ``[num_steps]`` TensorDict of TorchRL transitions
    (``observation``, ``action``, ``("next", ...)``), ready for a replay
    buffer or :meth:`~torchrl_demorl.models.WorldModelTrainer.fit`.

    Args:
        env: a gymnasium id (wrapped with TorchRL's ``GymEnv``) or a TorchRL env.
        num_steps: number of transitions.

    Keyword Args:
        seed: env and action seed.
        device: device of the returned data.

    Examples:
        >>> data = random_transitions("Pendulum-v1", 50)
        >>> data.batch_size, data["next", "reward"].shape
        (torch.Size([50]), torch.Size([50, 1]))
    """
    num_steps = check_int("num_steps", num_steps, 1)
    seed = check_int("seed", seed)
    if isinstance(env, str):
        env = GymEnv(env, device=device)
    elif not isinstance(env, EnvBase):
        raise TypeError(
            f"env must be a gymnasium id (str) or a TorchRL EnvBase; got {type(env).__name__}"
        )
    env.set_seed(seed)
    torch.manual_seed(seed)
    # break_when_any_done=False: TorchRL resets finished episodes in place.
    data = env.rollout(num_steps, RandomPolicy(env.action_spec), break_when_any_done=False)
    return data.reshape(-1).to(device)
