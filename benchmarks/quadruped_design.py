"""Issue 32's quadruped experiment, fixed before its runs (git log shows when).

``benchmarks/quadruped.py`` runs and reports it; this file holds only what was decided before
any learning run, so that a reader can check the runs against it.

**Measured before deciding** (2-core AMD EPYC, AVX2, one thread; ``QuadrupedTG-v0``):

- The trajectory generator alone (zero modulation) walks 4.7 m in 20 s on flat ground: return
  160, lateral drift 0.44 m, no fall. It holds on slopes up to 0.1 rad of roll and pitch with
  no fall, but earns -261 to +243 there (uphill it stalls, across a slope it slides sideways
  up to 4.6 m); at roll 0.1 / pitch -0.2 it falls.
- A constant modulation (x shift -0.5, step length +1 on every leg) earns 394 on flat ground,
  2.5x the generator: the 1.3x target is within the action space.
- Uniform random modulations fall within ~250 steps (return -163).
- One environment step costs 3.7 ms; one SAC update (batch 256, 256x256) 16 ms.

**Fixed, not swept:**

- *Update ratio 2 per interaction* (``preset.utd_ratio=2``): MBPO's 20 costs ~4.4 h per
  50-episode run here; 2 keeps a 30,000-interaction run near 20 min.
- *Evaluation every 5 episodes* (``task.epoch_steps=5000``; 3 episodes each): an evaluation
  episode costs ~4 s, so evaluating every episode would add a third to the run.
- *Learner*: the ``sac`` preset's settings otherwise (target entropy -|A| = -16, 2,000
  uniform random interactions first). ``demorl`` is not run: on the leg its runs cost 2-3x
  ``sac``'s wall time and their critics diverged (``benchmarks/results/leg2r_v1``); its
  quadruped run waits for that diagnosis.

**Swept on diagnostic seeds**: where the policy trains. ``flat`` is ``QuadrupedTG-v0``;
``slopes`` draws each episode's slope roll and pitch uniformly within 0.1 rad (the range the
generator survives), the paper's setting, whose state carries the slope's orientation and
whose policy shapes its X/Y shifts by the torso's pitch and roll.
"""

from __future__ import annotations

ENV_ID = "torchrl_demorl/QuadrupedTG-v0"
SLOPE_RANGE = 0.1  # rad

#: The candidates' env keyword arguments.
CANDIDATES = {
    "flat": {},
    "slopes": {"terrain": "slope", "slope_range": SLOPE_RANGE},
}

#: Every run's recipe overrides besides its seed and candidate.
RUN_OVERRIDES = [
    "task=quadruped",
    "preset=sac",
    "preset.utd_ratio=2",
    "task.epoch_steps=5000",
    "task.eval_episodes=3",
]

DIAGNOSTIC = {"seeds": [100, 101], "total_steps": 15_000}  # disjoint from the comparison's

#: The fixed evaluation sets: 10 episodes each, reset seeds ``seed + i``. ``dynamics`` is the
#: transfer test (Tan et al. 2018's ranges: every mass +-20 %, friction +-30 %, motor
#: strength +-20 %), on flat ground, never trained on.
EVAL_EPISODES = 10
EVAL_SETS = {
    "flat": ({}, 30_000),
    "slopes": ({"terrain": "slope", "slope_range": SLOPE_RANGE}, 31_000),
    "dynamics": (
        {"dynamics_randomization": {"mass": 0.2, "friction": 0.3, "motor_strength": 0.2}},
        32_000,
    ),
}

#: The rule: the candidate whose diagnostic actors (final checkpoint, mean over the seeds)
#: gain the most return over the generator alone, averaged over the ``flat`` and ``slopes``
#: sets, among those with no fall on ``flat``; within TIE of each other, ``flat`` (the issue's
#: named task).
TIE = 10.0


def choose(gains: dict[str, float], flat_falls: dict[str, int]) -> str:
    """The rule above on ``{candidate: mean gain}`` and ``{candidate: falls on flat}``.

    Examples:
        >>> choose({"flat": 50.0, "slopes": 80.0}, {"flat": 0, "slopes": 0})
        'slopes'
        >>> choose({"flat": 75.0, "slopes": 80.0}, {"flat": 0, "slopes": 0})
        'flat'
        >>> choose({"flat": 50.0, "slopes": 80.0}, {"flat": 0, "slopes": 2})
        'flat'
    """
    ok = [c for c in CANDIDATES if flat_falls[c] == 0] or list(CANDIDATES)
    best = max(ok, key=gains.get)
    return "flat" if "flat" in ok and gains["flat"] >= gains[best] - TIE else best


#: The comparison on the chosen candidate: 5 paired seeds at 20 episodes (the paper's bound is
#: < 60), against the generator alone on every evaluation set. (30 episodes until 06:09 UTC,
#: before any comparison run: stage 1 ran at 8-15 interactions/s per run, two side by side,
#: so 5 seeds x 30,000 would take ~100 min beside stage 2; 20,000 takes ~60.)
COMPARISON = {"seeds": [0, 1, 2, 3, 4], "total_steps": 20_000}

# --- Budgets cut at 06:31 UTC, stage 1's slopes runs at 9,250 of 15,000, before any stage 2 or
# comparison run: beside the other work on this machine two runs make ~12 interactions/s each
# (21 when alone), so stage 2 (4 runs) and the comparison at the budgets above would end after
# this session. Stage 2 runs 10,000 interactions (scored against stage 1's choice at 15,000:
# conservative for stage 2), the comparison 15 episodes. Flat stage 1 at 15,000: -128 and
# -232 on the recipe's evaluation (the generator alone: 160).
STAGE2_STEPS = 10_000
COMPARISON["total_steps"] = 15_000
#: The issue's target, read on ``flat``: the actor's return >= 1.3x the generator's, with 0
#: falls in the 10 episodes; met if it holds on 4 of 5 seeds.
TARGET_RATIO = 1.3


# --- Stage 2, written at 06:05 UTC while stage 1's flat runs were at 7,000 of 15,000 -------
# Their evaluations at 5,000 interactions scored -138 and -51 (the generator alone: 160).
# Uniform random modulations at the v0 scale (shifts up to 4 cm, the step length +-4 cm
# around 6 cm) make the robot fall within ~250 steps, so the first 2,000 interactions and
# early SAC's wide actions are mostly falls. The field's answer for a policy-modulated
# generator (Iscen et al., PMTG, CoRL 2018) is a residual bounded well inside the gait: at half
# the scale (shifts up to 2 / 2 / 1.5 cm, the step length +-2 cm), measured before this was
# written, uniform random modulations fall in 0 of 3 episodes (returns -190 to -134) and the
# best constant modulation (x shift -1, step length +1) still earns 322, 2.0x the generator.
# Stage 2 runs only if stage 1's choice does not reach TARGET_RATIO on ``flat`` (the mean of
# its diagnostic seeds); its candidates are stage 1's choice with each of ``STAGE2``'s
# variants (below), same seeds and budget; the one with the highest rule score (gain over the
# generator, mean of flat and slopes), with 0 falls on flat, replaces stage 1's choice if it
# scores higher.
HALF_SCALE = {"max_shift": [0.02, 0.02, 0.015], "max_step_length_change": 0.02}

# --- Stage 2's second candidate, written at 06:09 UTC, stage 1's flat runs at 10,000 -------
# Their evaluations at 10,000 interactions: -69 and -174. Their logs show the other known cause:
# the reward is ~0.16 per step (m/s), 10-50x MuJoCo locomotion's, so SAC's entropy bonus
# (alpha starts at 1, |A| = 16) outweighs it for the first ~8,000 interactions (alpha 0.31 at
# 3,750, 0.04 at 7,750) and the critic's targets are mostly entropy (actor loss -133). The
# field's answer is a reward scale (Haarnoja et al. 2018 tune it per task). Stage 2's second
# candidate is the first at 10x every reward weight. Candidates are scored on the nominal
# reward (``EVAL_SETS`` keep the weights at their defaults; only the action's scale, part of
# the policy's parametrisation, follows the candidate: ``ACTION_KEYS``).
REWARD_X10 = {
    "forward_weight": 10.0,
    "drift_weight": 5.0,
    "energy_weight": 0.01,
    "tilt_weight": 10.0,
}
ACTION_KEYS = ("max_shift", "max_step_length_change")
STAGE2 = {"half": HALF_SCALE, "half_r10": {**HALF_SCALE, **REWARD_X10}}

# --- Stage 2's second candidate replaced at 06:33 UTC, before any stage 2 run ---------------
# Stage 1's flat actors, scored on the fixed sets: they fall in 8 and 1 of 10 flat episodes
# and walk 0.5 / -0.3 m (the generator: 0 falls, 4.7 m). With no alive bonus, every step of a
# poor gait earns less than 0 (uniform random modulations: -0.45 per step, of which -0.20 is
# the energy term), so ending the episode by falling is what the return rewards: a defect of
# the task. The locomotion field's answer is a reward for staying up (gymnasium's Hopper, Ant
# and Humanoid: ``healthy_reward``); 0.5 per step keeps even random modulations' steps
# positive. It replaces the 10x reward candidate, which leaves that incentive in place (10x a
# negative step is still negative); both cannot run in this session. Still scored on the
# nominal reward (no bonus).
STAGE2 = {"half": HALF_SCALE, "half_alive": {**HALF_SCALE, "alive_bonus": 0.5}}


def stage2_candidate(chosen: str, variant: str) -> dict:
    """A stage 2 candidate's env keyword arguments: stage 1's choice with ``STAGE2[variant]``."""
    return {**CANDIDATES[chosen], **STAGE2[variant]}


# --- The rule's result and a gap in it, written at 07:08 UTC before the comparison's runs ----
# `python benchmarks/quadruped.py choose --root runs/quad_diag` (runs/quad_choose.log), gain
# over the generator (mean of flat and slopes) and falls on flat over both seeds:
#   stage 1: flat -323.5 (9 falls), slopes -302.6 (13 falls): slopes;
#   stage 2: half-slopes -42.2 (1 fall; seed 100: 1.30x the generator on flat, 0 falls),
#            half_alive-slopes -265.8 (8 falls).
# Read literally, stage 2's rule keeps `slopes`: it lets a stage 2 candidate replace stage 1's
# choice only with 0 falls on flat, a condition written assuming stage 1's choice would have
# none (it has 13). Stage 1's own rule, applied to all three ("among those with no fall on
# flat", all of them when none has), chooses `half-slopes`, by 260 of return. A comparison on
# `slopes` was started by the script at 07:04 and stopped at 4,500 interactions
# (runs/quad_aborted_slopes, not scored). The comparison runs on `half-slopes`; both readings
# are reported.
CHOSEN = "half-slopes"
