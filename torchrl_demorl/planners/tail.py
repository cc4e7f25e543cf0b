"""What the planner's score sees after the planned steps: the policy's tail on the model.

The DMD-MPC score of M-DeMoRL (paper, Eq. 9) is ``C = sum_{h<H} gamma^h r_h +
gamma^H V(x_H)``: ``H`` planned rewards, then the critic's value of the state
reached. With a young critic that score is myopic. On Hopper-v5 every round of the
``demorl`` planner earned more than the policy over its own 5 steps in MuJoCo and
left the policy worse off afterwards (the plan-then-policy gain, plan then 50
policy steps against 55 policy steps, -2 to -28 in all 12 rounds measured;
``benchmarks/results/mechanism_critic``): the critic does not see that the states
the plans reach are states the policy falls from.

:class:`PolicyTail` lets the score look further on the model, as the simulator
check does for real: after the ``H`` planned steps the *policy* acts for
``steps`` more model steps, and the value is read there,

``C = sum_{h<H} gamma^h r_h + sum_{k<K} gamma^{H+k} r_{H+k} + gamma^{H+K} V(x_{H+K})``,

rewards after the first predicted ``done`` masked, and the value dropped for a
rollout that is done. This is the "model-based value expansion" of the terminal
value (Feinberg et al., 2018, MVE: the critic's target expanded with ``K`` model
steps of the policy) applied to the planner's score rather than to the critic's
target; LOOP (Sikchi et al., CoRL 2021) and TD-MPC read a learned value at the
end of a model rollout in the same way. Only the ``H`` planned steps are
optimised and stored; the tail is evaluation. It costs ``K`` more model steps
(and policy forwards) per scored sequence, counted in the planner's
``model_steps`` statistic.

Choices where the sources leave it open: the tail follows the policy's mean
(``sample=False``: the score of a sequence does not carry the policy's sampling
noise; ``sample=True`` samples the policy as SAC's soft value does); the same
model (elite, scoring) as the planned steps of that sequence.
"""

from __future__ import annotations

from torchrl.envs.utils import ExplorationType

from torchrl_demorl.planners import _rollouts
from torchrl_demorl.validation import check_bool, check_int

__all__ = ["PolicyTail"]


class PolicyTail:
    r"""``steps`` model steps of the policy after the ``H`` planned ones, before the value.

    Pass it as ``DMDMPCPlanner(tail=PolicyTail(steps=K))`` (a planner with a
    ``policy``), or ``policy_tail_steps: K`` in a preset's planner block
    (:class:`~.config.DMDMPCPlannerConfig`). Every score of the planner uses it:
    the candidates', and the "never worse" comparison of the plan's rollout
    with the policy's (then the plan's ``H`` steps plus ``K`` policy steps
    against ``H + K`` policy steps).

    Args:
        steps: ``K >= 1`` model steps of the policy after the planned ones.
        sample: the tail samples the policy (``ExplorationType.RANDOM``) instead of
            following its mean.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
        >>> from torchrl_demorl.planners import DMDMPCPlanner, GaussianProposal
        >>> policy = TensorDictModule(lambda o: -o[..., 2:], ["observation"], ["action"])
        >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), policy=policy, horizon=3,
        ...     alpha=1.0, num_candidates=16, tail=PolicyTail(steps=10),
        ...     proposal=GaussianProposal(generator=torch.Generator().manual_seed(0)))
        >>> _, stats = planner.plan_rollout(
        ...     TensorDict({"observation": torch.tensor([[1.0, 0.0, 0.5]])}, [1]),
        ...     return_stats=True)
        >>> int(stats["model_steps"])  # 16 candidates x (3 planned + 10 tail steps)
        208
        >>> PolicyTail(steps=0)
        Traceback (most recent call last):
        ...
        ValueError: steps must be an integer >= 1; got 0
    """

    uses_policy = True

    def __init__(self, *, steps: int, sample: bool = False) -> None:
        self.steps = check_int("steps", steps, 1)
        self.sample = check_bool("sample", sample)
        self.exploration = ExplorationType.RANDOM if self.sample else ExplorationType.DETERMINISTIC

    def rollout(self, stepper, state, policy, *, first_step: int):
        """The ``K`` policy steps from a rollout's last ``state``, steps ``first_step ..``
        (``first_step + K - 1``), ``policy(state, exploration) -> action`` as the tail says."""
        exploration = self.exploration
        return _rollouts.rollout(
            stepper, self.steps, state, lambda s, h: policy(s, exploration), first_step=first_step
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(steps={self.steps}, sample={self.sample})"
