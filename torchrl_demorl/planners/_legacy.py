"""0.1's keywords of :class:`~torchrl_demorl.planners.DMDMPCPlanner` and 0.2's flat planner
config keys, kept until 0.3.

Each is turned into the object (or the config section) that owns it now, as it was built
(``CHANGELOG.md``); the planner's and the config's modules keep only the call.
"""

from __future__ import annotations

from collections.abc import Mapping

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
        section = shift_section(
            shift,
            sample_shift=found.get("sample_shift", False),
            policy_candidates=policy_candidates if shift == "policy" else 0,
            previous_fill=found.get("previous_fill", "repeat"),
            execution=found.get("execution", "open_loop"),
        )
        shift = DMDMPCPlannerConfig(shift=section).make_shift()
        if shift.policy_candidates:  # 0.1 counted them among the num_candidates
            num_candidates = num_candidates - shift.policy_candidates
    if found := group(_STEPPER_KWARGS, stepper, "stepper"):
        stepper = DMDMPCPlannerConfig(stepper=found).make_stepper(env)
    if found := group(_ITERATION_KWARGS, iterations, "iterations"):
        found["steps"] = found.pop("optim_steps", 1)
        iterations = DMDIterations(**found)
    return shift, proposal, stepper, iterations, num_candidates


def shift_section(shift, *, sample_shift, policy_candidates, previous_fill, execution) -> dict:
    """0.2's flat shift keys as the ``shift`` section of :class:`DMDMPCPlannerConfig`."""
    from torchrl_demorl.validation import check_choice

    check_choice("execution", execution, ("open_loop", "feedback"))
    check_choice("shift", shift, ("policy", "previous", "zero"))
    if execution == "feedback":
        if shift != "policy" or sample_shift or policy_candidates:
            raise ValueError(
                "execution='feedback' plans offsets around the policy's mean: it needs "
                "shift='policy', sample_shift=False and policy_candidates=0 (now: "
                "shift: {name: feedback})"
            )
        return {"name": "feedback"}
    if shift == "policy":
        return {"name": "policy", "sample": sample_shift, "policy_candidates": policy_candidates}
    if shift == "previous":
        return {"name": "previous", "fill": previous_fill}
    return {"name": "zero"}


#: 0.2's flat keys of a planner config (a preset's ``planner:`` block) -> their new place
FLAT_PLANNER_KEYS = {
    "utility": "utility.name",
    "elite_fraction": "utility.elite_fraction (utility: {name: cem, ...})",
    "weighting": "utility.weighting (utility: {name: cem, ...})",
    "temperature": "utility.temperature (utility: {name: mppi, ...})",
    "shift": "shift.name",
    "sample_shift": "shift.sample (shift: {name: policy, ...})",
    "policy_candidates": "shift.policy_candidates (shift: {name: policy, ...})",
    "previous_fill": "shift.fill (shift: {name: previous, ...})",
    "execution": "shift.name: feedback (execution: feedback)",
    "action_std": "proposal.action_std",
    "std_source": "proposal.std_source",
    "covariance_step": "proposal.covariance_step",
    "noise_beta": "proposal.beta (proposal: {name: colored_noise, ...}; 0: name: gaussian)",
    "scoring": "stepper.scoring",
    "max_batch_elements": "stepper.max_batch_elements",
    "optim_steps": "iterations.steps",
    "population_decay": "iterations.population.rate (1: iterations.population: null)",
    "elite_carry_fraction": "iterations.elite_carry.fraction (0: iterations.elite_carry: null)",
    "elite_carry_across_rounds": "iterations.elite_carry.across_rounds",
    "early_stop_tolerance": "iterations.early_stop.tolerance (null: iterations.early_stop: null)",
    "policy_tail_steps": "tail.steps (0: tail: null)",
    "terminal_value": "value (false: value: null)",
    "terminal_value_critic": "value.target (target: true, online: false)",
    "terminal_value_samples": "value.num_samples",
}


_FLAT_GROUPS = {
    "utility": ("utility", "elite_fraction", "weighting", "temperature"),
    "shift": ("shift", "sample_shift", "policy_candidates", "previous_fill", "execution"),
    "proposal": ("action_std", "std_source", "covariance_step", "noise_beta"),
    "stepper": ("scoring", "max_batch_elements"),
    "iterations": (
        "optim_steps",
        "population_decay",
        "elite_carry_fraction",
        "elite_carry_across_rounds",
        "early_stop_tolerance",
    ),
    "tail": ("policy_tail_steps",),
    "value": ("terminal_value", "terminal_value_critic", "terminal_value_samples"),
}


def flat_planner_keys(values) -> list[str]:
    """The keys of a planner block that are 0.2's flat ones (``utility: cem``, not a section)."""
    return [
        k
        for k, v in values.items()
        if k in FLAT_PLANNER_KEYS and not (k in _FLAT_GROUPS and isinstance(v, Mapping))
    ]


def grouped_planner_config(values, *, warn: bool = True, complete: bool = False) -> dict:
    """A planner block with 0.2's flat keys regrouped into sections (as 0.2 built its objects),
    each flat key warned about once with the key that replaces it; others are kept as given.

    A section of which no flat key is given is kept (or left to the config's default; with
    ``complete``, as 0.2 built it from its defaults: a stored run's block); a section given both
    ways is one ``ValueError``.

    Examples:
        >>> grouped_planner_config({"alpha": 1.0, "optim_steps": 3}, warn=False)
        {'alpha': 1.0, 'iterations': {'steps': 3, 'population': None, 'elite_carry': None, 'early_stop': None}}
    """
    flat = flat_planner_keys(values)
    if not flat:
        return dict(values)
    from torchrl_demorl.validation import check_choice

    for key in flat if warn else ():
        warn_deprecated(
            f"the planner setting {key!r}", replacement=FLAT_PLANNER_KEYS[key], stacklevel=4
        )
    get = {**_FLAT_DEFAULTS, **{k: values[k] for k in flat}}.get
    out = {k: v for k, v in values.items() if k not in flat}
    sections = {name for name, keys in _FLAT_GROUPS.items() if complete or set(keys) & set(flat)}
    both = sorted(sections & set(out))
    if both:
        raise ValueError(
            f"planner section {both[0]!r} given together with 0.2's flat keys "
            f"{sorted(set(_FLAT_GROUPS[both[0]]) & set(flat))}; give the section only"
        )
    new = {}
    check_choice("utility", get("utility"), ("cem", "mppi"))
    new["utility"] = (
        {"name": "cem", "elite_fraction": get("elite_fraction"), "weighting": get("weighting")}
        if get("utility") == "cem"
        else {"name": "mppi", "temperature": get("temperature")}
    )
    new["shift"] = shift_section(
        get("shift"),
        sample_shift=get("sample_shift"),
        policy_candidates=get("policy_candidates"),
        previous_fill=get("previous_fill"),
        execution=get("execution"),
    )
    proposal = {k: get(k) for k in ("action_std", "std_source", "covariance_step")}
    beta = get("noise_beta")
    colored = {"name": "colored_noise", "beta": beta}
    new["proposal"] = {"name": "gaussian", **proposal} if beta == 0 else {**colored, **proposal}
    new["stepper"] = {k: get(k) for k in ("scoring", "max_batch_elements")}
    rate, fraction, tolerance = (
        get(k) for k in ("population_decay", "elite_carry_fraction", "early_stop_tolerance")
    )
    carry = {"fraction": fraction, "across_rounds": get("elite_carry_across_rounds")}
    new["iterations"] = {
        "steps": get("optim_steps"),
        "population": None if rate == 1 else {"rate": rate},
        "elite_carry": None if fraction == 0 else carry,
        "early_stop": None if tolerance is None else {"tolerance": tolerance},
    }
    new["tail"] = None if get("policy_tail_steps") == 0 else {"steps": get("policy_tail_steps")}
    critic = get("terminal_value_critic")
    check_choice("terminal_value_critic", critic, ("online", "target"))
    value = {"target": critic == "target", "num_samples": get("terminal_value_samples")}
    new["value"] = value if get("terminal_value") else None
    return {**out, **{name: new[name] for name in _FLAT_GROUPS if name in sections}}


# 0.2's defaults of the flat keys (DMDMPCPlannerConfig's then)
_FLAT_DEFAULTS = {
    "utility": "cem",
    "elite_fraction": 0.1,
    "weighting": "return",
    "temperature": 1.0,
    "shift": "policy",
    "sample_shift": False,
    "policy_candidates": 0,
    "previous_fill": "repeat",
    "execution": "open_loop",
    "action_std": None,
    "std_source": "fixed",
    "covariance_step": 0.0,
    "noise_beta": 0.0,
    "scoring": None,
    "max_batch_elements": None,
    "optim_steps": 1,
    "population_decay": 1.0,
    "elite_carry_fraction": 0.0,
    "elite_carry_across_rounds": True,
    "early_stop_tolerance": None,
    "policy_tail_steps": 0,
    "terminal_value": True,
    "terminal_value_critic": "online",
    "terminal_value_samples": 1,
}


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
