"""0.1's keywords of :class:`~torchrl_demorl.planners.DMDMPCPlanner`, kept until 0.3.

Each is turned into the object that owns it now, as 0.1 built it (``CHANGELOG.md``); the
planner's module keeps only the call.
"""

from __future__ import annotations

from torchrl_demorl._deprecation import warn_deprecated
from torchrl_demorl.planners.budget import DMDIterations
from torchrl_demorl.planners.proposals import GaussianProposal

# 0.1's keywords of DMDMPCPlanner -> their replacement (kept until 0.3; CHANGELOG.md)
_PROPOSAL_KWARGS = ("action_std", "std_source", "covariance_step")
_SHIFT_KWARGS = ("sample_shift", "num_policy_candidates", "previous_fill", "execution")
_STEPPER_KWARGS = ("scoring", "max_batch_elements")
_ITERATION_KWARGS = ("optim_steps", "population", "elite_carry", "early_stop")
DEPRECATED_KWARGS = {
    **{k: f"proposal=GaussianProposal({k}=...)" for k in _PROPOSAL_KWARGS},
    "sample_shift": "shift=PolicyShift(sample=...)",
    "num_policy_candidates": (
        "shift=PolicyShift(policy_candidates=k) (added on top of num_candidates: "
        "pass num_candidates=M - k for 0.1's M in all)"
    ),
    "previous_fill": "shift=PreviousMeanShift(fill=...)",
    "execution": "shift=FeedbackShift() (execution='feedback')",
    "scoring": "stepper=EnsembleStepper(env, scoring=...)",
    "max_batch_elements": "stepper=EnsembleStepper(env, max_batch_elements=...) (or EnvStepper)",
    "optim_steps": "iterations=DMDIterations(steps=...)",
    **{k: f"iterations=DMDIterations({k}=...)" for k in _ITERATION_KWARGS[1:]},
    "generator": "proposal=GaussianProposal(generator=...) (the proposal draws the noise)",
    "tensor_path": None,  # the tensor path is the only one
    "check_finite": None,  # non-finite inputs are always refused
}


def from_deprecated(legacy, env, shift, proposal, stepper, iterations, num_candidates):
    """0.1's keywords turned into the objects that own them now, as 0.1 built them."""
    from torchrl_demorl.planners.config import DMDMPCPlannerConfig  # imports this module

    def group(names, given, what):
        found = {k: legacy[k] for k in names if k in legacy}
        if found and given is not None:
            raise TypeError(
                f"DMDMPCPlanner got {what}= and its deprecated keywords {sorted(found)}; "
                f"pass the settings inside {what}= only"
            )
        return found

    if found := group(_PROPOSAL_KWARGS, proposal, "proposal"):
        proposal = GaussianProposal(**found)
    if legacy.get("generator") is not None:  # 0.2's planner-level generator
        proposal = GaussianProposal() if proposal is None else proposal
        if proposal.generator is not None:
            raise TypeError(
                "DMDMPCPlanner got generator= and a proposal with its own generator; pass "
                "the generator to the proposal only"
            )
        proposal.generator = legacy["generator"]
    if found := group(_SHIFT_KWARGS, None if isinstance(shift, str) else shift, "shift"):
        policy_candidates = found.pop("num_policy_candidates", 0)
        cfg = DMDMPCPlannerConfig(
            shift=shift,
            sample_shift=found.get("sample_shift", False),
            policy_candidates=policy_candidates if shift == "policy" else 0,
            previous_fill=found.get("previous_fill", "repeat"),
            execution=found.get("execution", "open_loop"),
        )
        shift = cfg.make_shift()
        if cfg.policy_candidates:  # 0.1 counted them among the num_candidates
            num_candidates = num_candidates - cfg.policy_candidates
    if found := group(_STEPPER_KWARGS, stepper, "stepper"):
        stepper = DMDMPCPlannerConfig(**found).make_stepper(env)
    if found := group(_ITERATION_KWARGS, iterations, "iterations"):
        found["steps"] = found.pop("optim_steps", 1)
        iterations = DMDIterations(**found)
    return shift, proposal, stepper, iterations, num_candidates


class LegacyPlannerMethods:
    """0.1's methods of :class:`~torchrl_demorl.planners.DMDMPCPlanner`, kept until 0.3."""

    def reset(self) -> None:
        """Deprecated (0.1's way to forget the warm start); it has no effect, removed in 0.3.

        The carried state now lives in the tensordict: an env with
        ``planner.make_tensordict_primer()`` appended zero-fills it on reset, and TorchRL's
        ``InitTracker`` (``"is_init"``) makes the planner ignore it there.

        Examples:
            >>> import warnings
            >>> from torchrl_demorl.envs.analytic import PendulumDynamicsEnv
            >>> from torchrl_demorl.planners import DMDMPCPlanner
            >>> planner = DMDMPCPlanner(env=PendulumDynamicsEnv(), horizon=3, alpha=1.0,
            ...     shift="previous")
            >>> with warnings.catch_warnings(record=True) as caught:
            ...     warnings.simplefilter("always")
            ...     planner.reset()
            >>> caught[0].category.__name__
            'DeprecationWarning'
        """
        warn_deprecated(
            "DMDMPCPlanner.reset()",
            replacement="the env's reset with planner.make_tensordict_primer() appended "
            "(and InitTracker), where the warm start lives now",
        )
