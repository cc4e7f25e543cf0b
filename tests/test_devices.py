"""The world model, SAC's update and the inner loop on every available device.

Each test runs on CPU here and on CUDA where a GPU is present (``device`` fixture of
``conftest.py``): the parts take ``device=`` and keep their tensors there.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_demorl.collectors import ModelRolloutCollector
from torchrl_demorl.data import MixedReplayBuffer, make_transition_buffer
from torchrl_demorl.envs import EnsembleModelEnv
from torchrl_demorl.model_based import ModelBasedImagination
from torchrl_demorl.models import ProbabilisticEnsemble, WorldModel, WorldModelTrainer
from torchrl_demorl.objectives import (
    PlannedActionConstraint,
    SACUpdate,
    make_sac_loss,
    make_sac_modules,
    make_sac_optimizers,
)

from helpers import fake_transitions, generator


def transitions(n: int, device, seed: int = 0) -> TensorDict:
    """A damped drift with a quadratic cost: a map the world model learns in a few epochs."""
    return fake_transitions(
        n,
        action_bound=2.0,
        seed=seed,
        next_observation=lambda obs, act: obs + 0.1 * act - 0.05 * obs,
        reward=lambda obs, act: -(obs**2).sum(-1, keepdim=True),
        device=device,
    )


def world_model(device) -> WorldModel:
    ens = ProbabilisticEnsemble(
        4, 4, num_members=4, num_elites=3, hidden_features=32, device=device
    )
    return WorldModel(ens, observation_dim=3, action_dim=1, generator=generator(0, device))


def test_world_model_fits_and_predicts_on_the_device(device):
    wm = world_model(device)
    data = transitions(600, device)
    trainer = WorldModelTrainer(wm, max_epochs=30, min_steps_per_epoch=10)
    metrics = trainer.fit(data)
    assert metrics["elite_holdout_mse"] < 0.5  # a linear map: learned (normalised targets)
    out = wm(data[:8].select("observation", "action").clone())
    assert out["next", "observation"].device.type == device.type
    assert torch.isfinite(out["next", "observation"]).all()


def test_sac_update_with_the_planned_action_term_on_the_device(device):
    spec = Bounded(-2.0, 2.0, shape=(1,), device=device)
    actor, qvalue = make_sac_modules(3, spec, hidden_sizes=(32, 32), device=device)
    loss, target = make_sac_loss(actor, qvalue)
    update = SACUpdate(
        loss, target, make_sac_optimizers(loss), constraint=PlannedActionConstraint(weight=0.4)
    )
    real, imagined = (
        make_transition_buffer(100, device=device),
        make_transition_buffer(100, device=device),
    )
    real.extend(transitions(100, device, seed=1))
    imagined.extend(transitions(100, device, seed=2))
    batches = MixedReplayBuffer(
        real, imagined, real_ratio=0.5, batch_size=32, imagined_key="imagined"
    )
    first = {k: float(v) for k, v in update(batches.sample()).items()}
    for _ in range(20):
        last = update(batches.sample())
    assert all(torch.isfinite(torch.as_tensor(v)) for v in last.values())
    assert float(last["loss_qvalue"]) != first["loss_qvalue"]
    assert next(loss.parameters()).device.type == device.type


def test_inner_loop_fills_d_mpc_on_the_device(device):
    wm = world_model(device)
    env = EnsembleModelEnv(wm, action_spec=Bounded(-2.0, 2.0, shape=(1,), device=device))
    actor, _ = make_sac_modules(3, env.action_spec, hidden_sizes=(16,), device=device)
    d_env = make_transition_buffer(200, device=device)
    d_env.extend(transitions(200, device))
    collector = ModelRolloutCollector(env, d_env, policy=actor, horizon=2, num_start_states=8)
    mb = ModelBasedImagination(WorldModelTrainer(wm, max_epochs=2), collector, device=device)
    mb.fit()
    d_mpc = mb.imagine(epoch=0)
    assert len(d_mpc) == 16
    assert d_mpc[:4]["next", "observation"].device.type == device.type
