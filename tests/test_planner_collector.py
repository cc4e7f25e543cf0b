"""The planner as the policy of a TorchRL ``Collector``: quiet, and its warm start carried."""

from __future__ import annotations

import warnings

import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv

from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
from torchrl_demorl.planners import DMDMPCPlanner, GaussianProposal, PreviousMeanShift


class RecordingShift(PreviousMeanShift):
    """``PreviousMeanShift`` that records, each round, the mean it read and the prior it made."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.read, self.priors = [], []

    def prior(self, td, *, policy_actions, zeros):
        prior = super().prior(td, policy_actions=policy_actions, zeros=zeros)
        carried = td.get(self.mean_key, None)
        self.read.append(None if carried is None else carried.clone())
        self.priors.append(prior.clone())
        return prior


def _collect(env_transforms, frames=6, episode=3):
    shift = RecordingShift(mean_key="plan_mean", fill="repeat")
    planner = DMDMPCPlanner(
        env=PendulumDynamicsEnv(),
        horizon=5,
        alpha=0.5,  # mean = (1 - alpha) prior + alpha g: the carried plan shapes the next one
        shift=shift,
        num_candidates=32,
        proposal=GaussianProposal(generator=torch.Generator().manual_seed(0)),
    )
    env = PendulumDynamicsEnv()
    if env_transforms:
        env = TransformedEnv(env, Compose(InitTracker(), planner.make_tensordict_primer()))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        collector = Collector(
            env, planner, frames_per_batch=frames, total_frames=frames, max_frames_per_traj=episode
        )
        shift.read.clear(), shift.priors.clear()  # the collector's probe of the policy's outputs
        batch = next(iter(collector))
        collector.shutdown()
    return batch, shift, [str(w.message) for w in caught]


def test_planner_in_collector_carries_its_warm_start_quietly():
    batch, shift, messages = _collect(env_transforms=True)  # two episodes of 3 steps
    assert not [m for m in messages if "missing transforms" in m], messages
    means = batch["next", "plan_mean"]  # [T, H, 1]: the plan each step wrote (and carried on)
    assert means.shape == (6, 5, 1)
    assert batch["is_init"].flatten().tolist() == [True, False, False] * 2
    assert len(shift.priors) == 6  # one planning round per step
    for t in (0, 3):  # a new episode: the prior is zero whatever the env carried in
        assert torch.equal(shift.priors[t], torch.zeros(1, 5, 1))
    for t in (1, 2, 4, 5):
        previous = means[t - 1]
        # what the planner read at step t is what it wrote at step t - 1 ...
        assert torch.equal(shift.read[t].reshape(previous.shape), previous)
        # ... and its prior is that plan shifted by one step, its last action repeated
        shifted = torch.cat([previous[1:], previous[-1:]])
        assert torch.equal(shift.priors[t].reshape(shifted.shape), shifted)
        assert shifted.abs().sum() > 0
        assert not torch.equal(means[t], previous)  # the plan moves step to step


def test_planner_in_collector_without_its_primer_warns_and_carries_nothing():
    batch, shift, messages = _collect(env_transforms=False)
    assert [m for m in messages if "missing transforms" in m], messages
    assert "is_init" not in batch.keys()
    # the mean written under ("next", key) is not in the env's specs: the collector drops it,
    # so every round starts from the zero prior (TorchRL's TdMpc2Planner behaves the same)
    assert shift.read == [None] * 6
    assert all(prior.abs().sum() == 0 for prior in shift.priors)
