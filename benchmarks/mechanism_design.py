"""The mechanism experiment's design, fixed before its runs: arms, comparisons, target, rule.

``benchmarks/mechanism.py`` runs it; this file holds only what was decided before any run
(its git history shows when), so that a reader can check the runs against it.
"""

from __future__ import annotations

from dataclasses import dataclass

from stats import excludes_zero_above

from torchrl_demorl.collectors import STORED_ACTIONS

REAL_RATIO = 0.05  # MBPO's share of real transitions in each SAC batch
PLANNER_HORIZON = 5  # the paper's horizon schedule starts at 5

PLANNERS = {
    "demorl": dict(
        utility="cem",
        elite_fraction=0.1,
        alpha=1.0,
        optim_steps=5,
        action_std=0.5,
        num_candidates=100,
        sample_shift=False,
        scoring="mean",
        execution="open_loop",
        never_worse=True,
    ),
}
# the same planner with MPPI's exponential utility (not the mopac preset's own settings)
PLANNERS["mopac"] = {**PLANNERS["demorl"], "utility": "mppi", "temperature": 1.0}
# alpha = 0 with a policy shift: the policy's own H-step rollout (its mean, or sampled)
PLANNERS["policy_mean"] = {**PLANNERS["demorl"], "alpha": 0.0}
PLANNERS["policy_sampled"] = {**PLANNERS["demorl"], "alpha": 0.0, "sample_shift": True}


@dataclass(frozen=True)
class Arm:
    """Where an arm's imagined data comes from, and how much of it per SAC update.

    Every arm but ``none`` gets the same number of imagined transitions per SAC update
    (``--imagined-per-update``; ``volume="mbpo"``: MBPO's own, 10 / 20 start states per
    update at H = 1), so arms differ in what the data is, not in how often each transition
    is reused: start states per round = volume x updates per round / transitions stored per
    start state (``store_steps`` or the horizon).

    Attributes:
        planner: a :data:`PLANNERS` key; ``None``: MBPO's sampled policy rollouts.
        horizon: model steps per start state.
        planner_overrides: :class:`DMDMPCPlannerConfig` fields on top of the planner's.
        labels, label_penalty, stored_actions, store_steps: the inner loop's stored-data
            options (:mod:`torchrl_demorl.collectors.stored_data`; ``None``: today's).
        planned_action_weight: the TD3+BC term toward the planned actions (0: off).
        branch_steps: the planner also starts from the policy's own sampled model rollout of
            this many steps from each real start state (``ModelRolloutCollector``'s).
        real_ratio: share of real rows in each SAC batch.
        volume: ``"equal"`` (``--imagined-per-update``) or ``"mbpo"`` (MBPO's own).
        imagined: ``False`` for the real-data-only arm.
    """

    planner: str | None = None
    horizon: int = 1
    planner_overrides: tuple = ()
    labels: str | None = None
    label_penalty: float = 1.0
    stored_actions: str | None = None
    store_steps: int | None = None
    planned_action_weight: float = 0.0
    branch_steps: int = 0
    real_ratio: float = REAL_RATIO
    volume: str = "equal"
    imagined: bool = True

    @property
    def stored_per_start(self) -> int:
        """Stored transitions per start state (a stored-actions option may store two a state)."""
        per_state = STORED_ACTIONS[self.stored_actions or "plan"].transitions_per_state
        return (self.store_steps or self.horizon) * per_state * (1 + self.branch_steps)


H = PLANNER_HORIZON
# Written before any run of this design (fair volume, issue 18 item 3); the arms in the
# order they are run. The demorl options are each one change on top of ``demorl``.
ARMS = {
    # the comparison
    "none": Arm(real_ratio=1.0, imagined=False),
    "mbpo": Arm(),
    "demorl": Arm(planner="demorl", horizon=H),
    # decomposition: imagined states and determinism (policy H5), the plan's first step
    "policy_h5_sampled": Arm(planner="policy_sampled", horizon=H),
    "policy_h5_mean": Arm(planner="policy_mean", horizon=H),
    "demorl_first_step": Arm(planner="demorl", horizon=H, store_steps=1),
    "demorl_first_step_noise": Arm(
        planner="demorl", horizon=H, store_steps=1, stored_actions="plan_with_policy_noise"
    ),
    # inner-loop options (issue 18 item 2)
    "demorl_independent": Arm(planner="demorl", horizon=H, labels="independent"),
    "demorl_elite_mean": Arm(planner="demorl", horizon=H, labels="elite_mean"),
    # MOPO's lambda = 1 in raw observation units moved HalfCheetah's labels by -1.47 a step
    # against a selection bias of +0.01 (benchmarks/results/stored_labels, a label-bias
    # diagnostic, before any run of this arm): 0.01 puts the penalty at the bias's scale
    "demorl_pessimistic": Arm(
        planner="demorl", horizon=H, labels="pessimistic", label_penalty=0.01
    ),
    "demorl_noise": Arm(planner="demorl", horizon=H, stored_actions="plan_with_policy_noise"),
    "demorl_no_value": Arm(
        planner="demorl", horizon=H, planner_overrides=(("terminal_value", False),)
    ),
    "demorl_target_value": Arm(
        planner="demorl",
        horizon=H,
        planner_overrides=(("terminal_value_critic", "target"), ("terminal_value_samples", 4)),
    ),
    # TD3+BC's alpha = 2.5 is PlannedActionConstraint's weight 0.4 (its docstring)
    "demorl_bc": Arm(planner="demorl", horizon=H, planned_action_weight=0.4),
    # the score past the horizon (PolicyTail), written 2026-12-17 ~12:30 UTC before any run of
    # these arms: the plans are myopic (true 5-step gain > 0 but plan-then-policy gain < 0 in
    # all 12 demorl rounds on Hopper, results/mechanism_critic), so the candidates are scored
    # with K = 10 policy steps on the model after the 5 planned ones before V is read
    # (H + K = 15, MBPO's own longest Hopper rollout); alone, and with the first planned step
    # stored (the best decomposition arm so far)
    "demorl_tail": Arm(planner="demorl", horizon=H, planner_overrides=(("policy_tail_steps", 10),)),
    "demorl_first_step_tail": Arm(
        planner="demorl",
        horizon=H,
        store_steps=1,
        planner_overrides=(("policy_tail_steps", 10),),
    ),
    # the plan's states with the policy's own sampled actions there (labels: one model step at
    # them), written 2026-12-17 ~12:05 UTC before any run: with demorl it splits the harm of
    # the states the plans reach from that of the planned actions (policy_h5_sampled: both the
    # policy's)
    "demorl_policy_actions": Arm(
        planner="demorl", horizon=H, stored_actions="policy_at_planned_states"
    ),
    # at each real start state both the planned first action and the policy's own sample
    # (two transitions a state, half the start states), written 2026-12-17 ~12:15 UTC before
    # any run: the first planned step from real states learns (demorl_first_step), but
    # falls short of mbpo's policy actions at the same states
    "demorl_first_step_mixed": Arm(
        planner="demorl", horizon=H, store_steps=1, stored_actions="plan_and_policy"
    ),
    # planned data at the policy's own states, written 2026-12-17 ~13:50 UTC before any run:
    # the plans' own states lie far from the policy's (state shift 0.34 vs 0.08) and SAC fails
    # on them (results/mechanism_states), so the planner starts from the real states and the
    # states of the policy's sampled 4-step model rollout from them (policy_h5_sampled's
    # states), and stores its first step beside the policy's own there (the mixed arm's data)
    "demorl_branch_mixed": Arm(
        planner="demorl",
        horizon=H,
        store_steps=1,
        stored_actions="plan_and_policy",
        branch_steps=4,
    ),
    "demorl_branch_first_step": Arm(planner="demorl", horizon=H, store_steps=1, branch_steps=4),
    # the control of demorl_branch_mixed, written 2026-12-17 23:09 UTC before any run: the same
    # planner starts (real + the policy's 4-step model rollout states) and layout, with the
    # planned first step replaced by a second policy sample (TwoPolicyActions): it separates
    # the planned actions at imagined states from the branched start design (a fifth of the
    # real start states of demorl_first_step_mixed, each state stored twice). See BRANCH_CONTROL
    "policy_branch_twice": Arm(
        planner="demorl",
        horizon=H,
        store_steps=1,
        stored_actions="policy_twice",
        branch_steps=4,
    ),
    # the control of demorl_first_step_mixed's start states, written 2026-12-18 05:45 UTC
    # before any run: mbpo's data (the policy's sampled action, one model step, at real start
    # states) with two samples at each of half as many states, the mixed arm's layout (625
    # start states a round, not mbpo's 1,250). The planner is the policy itself at H = 1 with
    # one candidate (alpha 0: the candidates move nothing), so it costs about what mbpo
    # costs. See SCARCE_10K_STATES
    "policy_twice_real": Arm(
        planner="policy_sampled",
        horizon=1,
        store_steps=1,
        stored_actions="policy_twice",
        planner_overrides=(("num_candidates", 1), ("optim_steps", 1)),
    ),
    # the direct route, written 2026-12-18 06:54 UTC before any run: SCARCE_10K_STATES found
    # the planned first actions add nothing through the critic (mixed - policy_twice_real
    # -7.4 [-93.9, +79.9]), so the actor is pulled toward the stored actions of D_MPC by
    # TD3+BC's term (PlannedActionConstraint, weight 0.4 = TD3+BC's alpha 2.5), one change on
    # the mixed arm (half its imagined rows are the policy's own samples). See SCARCE_10K_BC
    "demorl_first_step_mixed_bc": Arm(
        planner="demorl",
        horizon=H,
        store_steps=1,
        stored_actions="plan_and_policy",
        planned_action_weight=0.4,
    ),
    # real ratio 0.8 (MoPAC's)
    "mbpo_real08": Arm(real_ratio=0.8),
    "demorl_real08": Arm(planner="demorl", horizon=H, real_ratio=0.8),
    # MBPO's own volume (10 / 20 start states per update at H = 1)
    "mbpo_own": Arm(volume="mbpo"),
    "demorl_own": Arm(planner="demorl", horizon=H, store_steps=1, volume="mbpo"),
}
COMPARISONS = (
    ("demorl", "mbpo"),
    ("demorl", "none"),
    ("mbpo", "none"),
    *((name, "demorl") for name in ARMS if name.startswith(("demorl_", "policy_h5"))),
    ("mbpo_real08", "mbpo"),
    ("mbpo_own", "mbpo"),
    ("policy_branch_twice", "demorl_branch_mixed"),
    ("policy_branch_twice", "mbpo"),
    ("demorl_branch_mixed", "demorl_first_step_mixed"),
    # the scarce-data leg (SCARCE)
    ("demorl_first_step_mixed", "mbpo"),
    ("demorl_first_step_mixed", "none"),
    # its start-state control (SCARCE_10K_STATES_RULE's (i) and (ii))
    ("policy_twice_real", "mbpo"),
    ("demorl_first_step_mixed", "policy_twice_real"),
    # the direct route (SCARCE_10K_BC_RULE)
    ("demorl_first_step_mixed_bc", "demorl_first_step_mixed"),
    ("demorl_first_step_mixed_bc", "mbpo"),
    ("demorl_first_step_mixed_bc", "policy_twice_real"),
    # real ratio and volume (SCARCE_10K_RATIO_RULE)
    ("demorl_real08", "mbpo_real08"),
    ("demorl_real08", "none"),
    ("mbpo_real08", "none"),
    ("mbpo_own", "none"),
    # the options beside mbpo (SCARCE_OPTIONS_RULE; added with the report, after the runs)
    ("demorl_independent", "mbpo"),
    ("demorl_pessimistic", "mbpo"),
    ("demorl_target_value", "mbpo"),
)
PRIMARY = "demorl-mbpo"  # the comparison of the target
TARGET = (
    "at equal imagined transitions per SAC update, SAC trained on the demorl planner's data "
    "does at least as well as SAC trained on MBPO's rollouts (paired mean of demorl - mbpo "
    ">= 0 at the last eval point), with the bootstrap 95% interval above zero on at least one "
    "task; and demorl - none >= 0 on at least one task"
)
# The decision rule, fixed before the runs: an option arm ``demorl_X`` becomes the demorl
# preset's default only if, on every task run with >= 7 paired seeds, its difference
# ``demorl_X - demorl`` over the mean of the eval points after 0 has its bootstrap 95%
# interval above zero and its paired mean at the last eval point is >= 0; of several
# winners, the one with the largest mean difference. No arm is chosen on one eval point.
DECISION_RULE = (
    "an option arm replaces demorl's default only if, on every task of the design "
    "(HalfCheetah and Hopper) with >= 7 paired seeds, its difference to demorl over the mean "
    "of the eval points after 0 has its 95% interval above zero and its paired mean at the "
    "last eval point is >= 0 (largest mean difference among several winners)"
)
# Made stricter on 2026-12-17 06:58 UTC, after the first Hopper seeds, before any arm had 7:
# "every task run" -> every task of the design, so that one task alone cannot decide.
DESIGN_TASKS = ("halfcheetah", "hopper")
# What the tail arms must show on the diagnostic, fixed with them before their runs: the
# plan-then-policy gain in MuJoCo (``true_tail_gain``, plan then 50 policy steps against 55
# policy steps) averaged over a run's rounds is >= 0 on most seeds, where demorl's is < 0 on
# every seed; this is the mechanism, the decision rule above decides the default.
TAIL_DIAGNOSTIC = (
    "demorl_tail's mean plan-then-policy gain over its rounds is >= 0 on a majority of seeds "
    "(demorl's: < 0 on every seed)"
)
# The branch control's reading, fixed with policy_branch_twice before its runs (2026-12-17
# 23:25 UTC). It runs in a leg of its own (results/mechanism_epyc: the same buffer, the model
# refitted on that machine, with mbpo, demorl_first_step_mixed and demorl_branch_mixed again).
BRANCH_CONTROL = (
    "over the mean of the eval points after 0, 7 paired seeds of the leg: if "
    "policy_branch_twice - demorl_branch_mixed has its 95% interval above 0, the planned "
    "actions at the imagined states are what costs SAC; if it includes 0 or lies below, the "
    "branched start design (fewer real start states, each state stored twice) is, and the "
    "finding that planning at imagined states is the harm is withdrawn. The finding itself "
    "replicates on the refitted model if demorl_branch_mixed - demorl_first_step_mixed has "
    "its 95% interval below 0"
)
MIN_SEEDS = 7
DEFAULT_IMAGINED_PER_UPDATE = 2.0  # 1,250 imagined transitions per 625-update round


def decision(summary: dict, *, tasks=DESIGN_TASKS) -> dict:
    """:data:`DECISION_RULE` applied to every option arm ``demorl_*`` that has runs.

    A task of ``tasks`` without the arm's runs counts as not won.

    Returns ``{"arms": {arm: {"tasks": {task: wins}, "wins": bool}}, "winner": arm or None}``.
    """
    verdicts, tasks_needed = {}, tuple(tasks)
    for arm in (a for a in ARMS if a.startswith("demorl_")):
        tasks, means = {}, []
        for name, s in summary.items():
            d = s["differences"].get(f"{arm}-demorl")
            if d is None:
                continue
            last = d[str(s["eval_points"][-1])]
            tasks[name] = (
                d["mean"]["n"] >= MIN_SEEDS and excludes_zero_above(d["mean"]) and last["mean"] >= 0
            )
            means.append(d["mean"]["mean"])
        if tasks:
            won = all(tasks.get(name, False) for name in tasks_needed)
            verdicts[arm] = {"tasks": tasks, "wins": won, "mean": min(means)}
    winners = sorted(
        (a for a, v in verdicts.items() if v["wins"]), key=lambda a: -verdicts[a]["mean"]
    )
    return {"arms": verdicts, "winner": winners[0] if winners else None, "rule": DECISION_RULE}


# The scarce-real-data leg, written 2026-12-18 02:20 UTC before any of its runs. In the
# fixed 10k design mbpo - none = +0.1 (results/mechanism_states): imagined data adds nothing
# over 10,000 real transitions in 2,500 updates, so no arm can show a gain there. Here the real
# buffer is a uniform random 2,000 of the same 10,000 Hopper transitions (the same states, a
# fifth of them: each real row is drawn ~320 times by `none` in 2,500 updates, the regime in
# which MBPO's model data pays) and the model is fitted on those 2,000 only, for 125 epochs
# (the 10k fit's number of gradient steps; the trainer keeps each member's best holdout
# snapshot). Everything else is the fair-volume design's (2 imagined transitions per update,
# 2,500 updates, real ratio 0.05). Arms, run in this order: none, mbpo,
# demorl_first_step_mixed (the planned data that matched MBPO at 10k), demorl (the default).
SCARCE = dict(
    task="hopper",
    real_subset=2_000,
    model_epochs=125,
    arms=("none", "mbpo", "demorl_first_step_mixed", "demorl"),
    seeds=tuple(range(7)),
    out="benchmarks/results/mechanism_scarce",
)
# Its reading, fixed with it (mean of the eval points after 0, 7 paired seeds, bootstrap 95%):
SCARCE_RULE = (
    "(a) the leg can show a gain from imagined data only if mbpo - none has its interval above "
    "0; if it does not, the leg says that imagined data does not help at 2,000 real "
    "transitions either, and (b)-(c) are reported but claim nothing. (b) the issue's "
    "mechanism target is met on this leg if demorl_first_step_mixed - mbpo >= 0 (paired mean) "
    "and demorl_first_step_mixed - none has its interval above 0; it beats MBPO here only if "
    "demorl_first_step_mixed - mbpo has its interval above 0. (c) the same two readings for "
    "demorl, the default"
)


# A sizing diagnostic, written 2026-12-18 02:45 UTC, after the none and mbpo runs of SCARCE
# (their paired mean over the eval points after 0: mbpo - none about -10) and before any run of
# it: is the fixed-model design limited by SAC's 2,500 updates rather than by real data? The
# same scarce buffer and model, none and mbpo only, 10,000 updates (a D_MPC round every 625,
# 16 rounds), eval at 0, 2,500, 5,000, 7,500 and 10,000 updates, seeds 0-2 (a diagnostic: it
# sizes the next comparison, it decides no default).
SCARCE_LONG = dict(
    task="hopper",
    arms=("none", "mbpo"),
    seeds=(0, 1, 2),
    updates=10_000,
    out="benchmarks/results/mechanism_scarce/long_10k",
)
SCARCE_LONG_RULE = (
    "if mbpo - none over the last two eval points (7,500 and 10,000 updates) is > 0 on all 3 "
    "seeds and its mean is >= +30, the next comparison of planned data runs at 10,000 updates "
    "on this buffer; otherwise the fixed-model design is reported as unable to show a gain "
    "from imagined data at a length this machine affords, and the planned-data question moves "
    "to the online comparison (recipes, real data collected by each arm's policy)"
)


# The comparison at 10,000 updates, written 2026-12-18 03:11 UTC, before any of its planner
# runs, while SCARCE_LONG ran (its seed 0: mbpo 287.0 and none 131.5 at 10,000 updates, the
# critic of `none` overestimating by +65.6; seeds 1-2 not finished). It runs only if
# SCARCE_LONG_RULE says so. Its out dir is SCARCE_LONG's: the none and mbpo runs of seeds 0-2
# ARE those runs (same settings, so the same runs); seeds 3-6 and the planner arms are new.
# Run order: demorl_first_step_mixed (the target's arm), then mbpo and none for seeds 3-6,
# then demorl; resumable, partial seeds are committed as they finish.
SCARCE_10K = dict(
    task="hopper",
    arms=("none", "mbpo", "demorl_first_step_mixed", "demorl"),
    seeds=tuple(range(7)),
    updates=10_000,
    out="benchmarks/results/mechanism_scarce/long_10k",
)
SCARCE_10K_RULE = (
    "SCARCE_RULE's readings (a)-(c), over the mean of the eval points after 0 (2,500, 5,000, "
    "7,500, 10,000 updates), 7 paired seeds, bootstrap 95%. The decision rule's verdict on "
    "demorl_first_step_mixed is reported for this task; the default changes only by the "
    "decision rule (both tasks of the design), so not by this leg alone"
)


# HalfCheetah, the design's second task, written 2026-12-18 03:25 UTC before any of its runs:
# the same scarce leg (a uniform 2,000 of ../mechanism_fair's 10,000 HalfCheetah transitions,
# the model fitted on them for 125 epochs, both saved beside Hopper's in mechanism_scarce/),
# first its own sizing diagnostic, then, if that holds, the comparison, exactly as on Hopper.
# HalfCheetah's returns are on another scale, so the diagnostic's margin is relative.
SCARCE_LONG_HALFCHEETAH = {**SCARCE_LONG, "task": "halfcheetah"}
SCARCE_LONG_HALFCHEETAH_RULE = (
    "mbpo - none over the last two eval points (7,500 and 10,000 updates) > 0 on all 3 seeds "
    "and its mean >= 10% of none's mean return there; if so, SCARCE_10K runs on HalfCheetah "
    "too (same arms, seeds and rule), and the decision rule is applied on both tasks at "
    "10,000 updates"
)
SCARCE_10K_HALFCHEETAH = {**SCARCE_10K, "task": "halfcheetah"}


# A control, written 2026-12-18 05:45 UTC, before any of its runs, with SCARCE_10K's demorl
# runs under way (SCARCE_10K partial, 4 paired seeds: mbpo - none +49.7 [+6.8, +99.2],
# demorl_first_step_mixed - mbpo -20.0 [-64.9, +45.2]). Hypothesis: the mixed arm stores two
# transitions at each of 625 real start states a round, mbpo one at each of 1,250, and MBPO's
# data holds the critic back from overfitting the 2,000 real rows through its many distinct
# states. policy_twice_real is mbpo's data in the mixed arm's layout. Same leg, seeds, updates
# and out dir as SCARCE_10K.
SCARCE_10K_STATES = {**SCARCE_10K, "arms": ("policy_twice_real",)}
SCARCE_10K_STATES_RULE = (
    "mean of the eval points after 0, paired seeds (all 7 if they finish, else the seeds every "
    "arm has, at least 5), bootstrap 95%. (i) policy_twice_real - mbpo: its interval below 0 "
    "says halving the distinct start states at equal volume costs SAC return here; (ii) "
    "demorl_first_step_mixed - policy_twice_real: interval above 0, the planned first actions "
    "help at equal states; below 0, they harm beyond the state count; including 0, the mixed "
    "arm's gap to mbpo is not attributed to its planned actions. Reported either way; it "
    "decides no default"
)


# The direct route, written 2026-12-18 06:54 UTC, before any of its runs, after
# SCARCE_10K_STATES's reading: the plans beat the policy in the simulator (+1.46 true 5-step
# gain in round 0) but SAC does not learn from them through its critic. Same leg, seeds,
# updates and out dir as SCARCE_10K; seeds run in pairs (0 1, 2 3, 4 5, 6).
SCARCE_10K_BC = {**SCARCE_10K, "arms": ("demorl_first_step_mixed_bc",)}
SCARCE_10K_BC_RULE = (
    "mean of the eval points after 0, paired seeds, bootstrap 95%: all 7 seeds, or (if the "
    "session ends first) the seeds finished, at least 5, reported as partial. (i) "
    "demorl_first_step_mixed_bc - demorl_first_step_mixed: interval above 0, the BC term turns "
    "the planned actions into SAC return; below 0, it harms; including 0, no effect shown. "
    "(ii) - mbpo and - policy_twice_real are reported beside it. It decides no default (one "
    "task)"
)


# Real ratio and volume, written 2026-12-18 15:37 UTC, before any run of these arms (issue 18
# item 3 asks for real ratio 0.05 and 0.8 and an arm at MBPO's own volume; the arms
# mbpo_real08, demorl_real08 and mbpo_own were written with the design and never run). Same
# leg, seeds, updates and out dir as SCARCE_10K (the one leg where imagined data pays:
# mbpo - none +53.5 [+24.3, +84.2]). Run order: demorl_real08 and mbpo_real08 in pairs of
# seeds, then mbpo_own. demorl at MBPO's own volume (demorl_own) is not run: 20 planned start
# states per update is 200,000 plans per run, about 20x the mixed arm's 10,000 plans, whose
# planning alone took 720-800 s a run on this CPU (about 4 h a run).
SCARCE_10K_RATIO = {**SCARCE_10K, "arms": ("demorl_real08", "mbpo_real08", "mbpo_own")}
SCARCE_10K_RATIO_RULE = (
    "mean of the eval points after 0, paired seeds, bootstrap 95%: all 7 seeds, or (if the "
    "session ends first) the seeds every arm has, at least 5, reported as partial. (i) real "
    "ratio: demorl_real08 - demorl with its interval above 0 says the default's planned data "
    "harms less at a fifth of the batch; demorl_real08 - none with its interval below 0 says "
    "it harms even there, above 0 that at MoPAC's ratio it helps; mbpo_real08 - mbpo and "
    "mbpo_real08 - none are reported beside it; the issue's target on this leg at 0.8 is "
    "demorl_real08 - mbpo_real08 >= 0 (paired mean). (ii) volume: mbpo_own - mbpo with its "
    "interval above 0 says the equal-volume design understates MBPO's data (MBPO learns more "
    "from 10x its fresh rollouts); including 0, equal volume does not handicap MBPO here. It "
    "decides no default (one task)"
)


# The label and terminal-value options of issue 18 item 2 that never ran in a learning arm,
# written 2026-12-18 15:43 UTC, before any of their runs, while SCARCE_10K_RATIO runs. On the
# scarce leg at 2,500 updates (SCARCE: the same 2,000-row buffer and EPYC model; demorl there
# learns -58.2 [-82.4, -28.8] below mbpo, so an option that removes the default's harm has
# room to show it). Each is one change on demorl: labels from an independent elite (MoPAC),
# the elite mean minus 0.01 x disagreement (MOPO; the penalty as in its arm's comment), the
# terminal value from the target critic with 4 action samples. They run only after
# SCARCE_10K_RATIO, in pairs of seeds, as far as the session allows.
SCARCE_OPTIONS = {
    **SCARCE,
    "arms": ("demorl_independent", "demorl_target_value", "demorl_pessimistic"),
}
SCARCE_OPTIONS_RULE = (
    "mean of the eval points after 0, paired seeds, bootstrap 95%: all 7 seeds, or the seeds "
    "every arm has (at least 5, reported as partial); an arm with fewer is reported as not "
    "run. For each option X: demorl_X - demorl with its interval above 0 says the option "
    "lessens the default's harm here; X - mbpo is reported beside it. The decision rule's "
    "verdict is printed, but the default changes only on both tasks of the design"
)
