"""Quadruped walking with a policy-modulated elliptical trajectory generator (PyBullet).

The paper's quadruped experiment (Mishra et al., ICRA 2022, Sec. "Hardware
training and transfer") trains StochLite in PyBullet: a fixed elliptical end-foot
trajectory generator tracked by a low-level joint controller, whose parameters
(shifts of the ellipse in X, Y and Z, step length) are the RL actions; the state
holds the torso pose and velocities and the slope's roll and pitch. StochLite's
model is not public, so this environment uses the Unitree A1 that ships with
``pybullet_data`` (see :class:`QuadrupedTGEnv` for why).
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from torchrl_demorl._utils import check_choice
from torchrl_demorl.robots._actions import checked_action
from torchrl_demorl.validation import check_int, check_range


class _OnFirstUse:
    """A module imported when first used: PyBullet prints its build time on import, and
    every recipe imports this file (the task registry), whether or not it walks a robot."""

    def __init__(self, name: str) -> None:
        self._name = name

    def __getattr__(self, attr: str):
        return getattr(importlib.import_module(self._name), attr)


p = _OnFirstUse("pybullet")
pybullet_data = _OnFirstUse("pybullet_data")

__all__ = [
    "QuadrupedTGEnv",
    "quadruped_termination",
    "QUADRUPED_OBS_LAYOUT",
    "QUADRUPED_ACTION_LAYOUT",
    "QUADRUPED_MIN_HEIGHT",
    "QUADRUPED_MAX_TILT",
    "DYNAMICS_PARAMETERS",
]

#: Legs in the order of the URDF (and of the action blocks).
LEG_NAMES = ("FR", "FL", "RR", "RL")
#: Terrains accepted by :class:`QuadrupedTGEnv`.
TERRAINS = ("flat", "slope")
#: Name of each observation entry, in order (rad, m/s in the torso frame, rad/s, m).
QUADRUPED_OBS_LAYOUT = (
    "roll",
    "pitch",
    "yaw",
    "vx",
    "vy",
    "vz",
    "wx",
    "wy",
    "wz",
    "slope_roll",
    "slope_pitch",
    "height",
    "sin_phase",
    "cos_phase",
)
#: Name of each action entry, in order: 4 per leg (x, y, z shift, step-length change).
QUADRUPED_ACTION_LAYOUT = tuple(
    f"{leg}_{what}"
    for leg in LEG_NAMES
    for what in ("x_shift", "y_shift", "z_shift", "step_length")
)
#: What ``dynamics_randomization`` may scale: every link's mass, the ground's and the toes'
#: lateral friction, and the motors' strength (the PD gains and the torque limit together).
DYNAMICS_PARAMETERS = ("mass", "friction", "motor_strength")
#: Default fall rule: torso height above the ground (m) below this ...
QUADRUPED_MIN_HEIGHT = 0.15
#: ... or |roll| or |pitch| (rad) above this.
QUADRUPED_MAX_TILT = 0.8

_ROLL, _PITCH, _HEIGHT = (QUADRUPED_OBS_LAYOUT.index(k) for k in ("roll", "pitch", "height"))
# Trot: diagonal pairs (FR, RL) and (FL, RR) half a period apart.
_TROT_OFFSETS = np.array([0.0, np.pi, np.pi, 0.0])
_MAX_SLOPE = 0.4  # rad; steeper slopes are beyond what an open-loop trot can hold


def quadruped_termination(
    observation: torch.Tensor,
    action: torch.Tensor,
    next_observation: torch.Tensor,
    *,
    min_height: float = QUADRUPED_MIN_HEIGHT,
    max_tilt: float = QUADRUPED_MAX_TILT,
) -> torch.Tensor:
    """Fall rule of :class:`QuadrupedTGEnv` as a batched function of the next observation.

    A fall is a torso height above the ground below ``min_height`` or a torso
    ``|roll|`` or ``|pitch|`` above ``max_tilt``. The defaults match the env's
    defaults; for other thresholds bind them with :func:`functools.partial`.

    Args:
        observation: observations ``[..., 14]`` (unused).
        action: actions ``[..., 16]`` (unused).
        next_observation: next observations ``[..., 14]`` (layout ``QUADRUPED_OBS_LAYOUT``).
        min_height: torso height threshold, m.
        max_tilt: roll/pitch threshold, rad.

    Returns:
        A boolean tensor ``[..., 1]``.

    Examples:
        >>> import torch
        >>> nxt = torch.zeros(3, 14)
        >>> nxt[:, 11] = torch.tensor([0.3, 0.1, 0.3])  # heights
        >>> nxt[2, 0] = 1.0  # rolled over
        >>> quadruped_termination(None, None, nxt).squeeze(-1).tolist()
        [False, True, True]
    """
    roll = next_observation[..., _ROLL : _ROLL + 1]
    pitch = next_observation[..., _PITCH : _PITCH + 1]
    height = next_observation[..., _HEIGHT : _HEIGHT + 1]
    return (height < min_height) | (roll.abs() > max_tilt) | (pitch.abs() > max_tilt)


class QuadrupedTGEnv(gym.Env):
    """12-joint quadruped (Unitree A1) trotting on flat ground or a slope, via a modulated TG.

    **Robot**: ``a1/a1.urdf`` from ``pybullet_data`` (12.5 kg, hip abduction +
    thigh + calf per leg, thigh and calf 0.2 m). Chosen over the other bundled
    quadrupeds because it has collision primitives (boxes, cylinders, sphere toes:
    fast, well-behaved contacts) and real joint limits, unlike ``mini_cheetah``
    (mesh collisions, continuous joints), and it is a modern 12-DoF leg layout like
    StochLite's, lighter than ``laikago``/``aliengo``. Motors: torque PD at the
    simulation rate, ``tau = kp (q_d - q) + kd (dq_d - dq)`` clipped to 33.5 N·m
    (the A1's peak), with ``dq_d`` the feed-forward joint velocity of the path.

    **Trajectory generator**: trot (FR+RL and FL+RR half a period apart). Each foot
    follows, in its hip frame (torso axes, origin at the abduction joint), the
    semi-ellipse with phase ``phi``::

        x = x_shift - (L / 2) cos(phi)
        y = y_nominal + y_shift                       (y_nominal: foot under the thigh)
        z = -stance_height + z_shift + step_height * max(sin(phi), 0)

    (swing forward through the upper half, stance back along the chord), solved
    by closed-form leg inverse kinematics.

    **Action** (16, in ``[-1, 1]``; see ``QUADRUPED_ACTION_LAYOUT``): per leg in the
    order FR, FL, RR, RL, ``[x_shift, y_shift, z_shift, step_length]`` modulations:
    shifts scaled by ``max_shift`` (m), step length ``L = step_length +
    a * max_step_length_change``. Zero action = the plain TG. Held for one policy step.

    **Observation** (14, float32; see ``QUADRUPED_OBS_LAYOUT``): torso roll, pitch,
    yaw (rad, world frame), linear velocity and angular velocity in the torso
    frame (m/s, rad/s, as an IMU and state estimator give them), slope roll and
    pitch (rad), torso height above the ground plane (m, along its normal; needed
    by the fall rule), and ``sin``/``cos`` of the gait phase (keeps the state Markov).

    **Reward** per policy step, with displacements along the ground plane's x
    (forward) and y (lateral) axes::

        forward_weight * v_forward - drift_weight * |v_lateral|
        - energy_weight * mean(sum |tau * dq|)
        - tilt_weight * ((roll - slope_roll)^2 + (pitch - slope_pitch)^2) + alive_bonus

    **Termination** on a fall, :func:`quadruped_termination` of the observation
    (height < ``min_height`` or ``|roll|``/``|pitch|`` > ``max_tilt``); truncation by
    ``max_episode_steps`` (1000 policy steps = 20 s when registered).

    **Slope**: a tilted infinite plane, orientation from ``slope_roll`` (about x)
    and ``slope_pitch`` (about y), PyBullet's Euler convention (``slope_pitch > 0``
    descends along +x). ``reset(options={"slope_roll": r, "slope_pitch": q})``
    changes it per episode on ``terrain="slope"``; ``slope_range > 0`` draws both
    uniformly in ``[-slope_range, slope_range]`` at every reset instead (the options
    still win), from the env's seeded generator.

    **Dynamics randomization** (the sim-to-real practice of Tan et al., RSS 2018, that
    the paper's "hardware transferable policies" rest on): ``dynamics_randomization``
    maps entries of ``DYNAMICS_PARAMETERS`` to relative half-widths ``w`` in ``[0, 1)``;
    every reset scales that quantity by a factor drawn uniformly in ``[1 - w, 1 + w]``.
    ``mass`` scales every link's mass (and so the inertia PyBullet derives from it),
    ``friction`` the ground's and the toes' lateral friction, ``motor_strength`` the PD
    gains and the torque limit. The factors of the current episode are
    ``env.dynamics_scales``. Draws happen only for what is enabled, after the slope's and
    before the joint noise, so that a default env's seeded episodes are unchanged.

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (TinyRenderer, works headless).
        terrain: ``"flat"`` or ``"slope"``.
        slope_roll: slope roll in rad (``terrain="slope"`` only), ``|.| <= 0.4``.
        slope_pitch: slope pitch in rad (``terrain="slope"`` only), ``|.| <= 0.4``.
        gait_period: trot period, s.
        step_length: nominal step length ``L``, m.
        step_height: swing foot lift, m.
        stance_height: nominal hip-to-foot height, m.
        max_shift: scale of the (x, y, z) shifts, m.
        max_step_length_change: scale of the step-length modulation, m.
        control_frequency: policy rate, Hz.
        sim_frequency: physics and joint-controller rate, Hz (a multiple of the policy rate).
        kp: joint PD stiffness, N·m/rad.
        kd: joint PD damping, N·m·s/rad.
        torque_limit: motor torque limit, N·m.
        friction: lateral friction of the ground and the toes.
        init_noise: half-width of the uniform noise on the initial joint angles, rad.
        slope_range: on ``terrain="slope"``, draw the slope's roll and pitch at every reset
            uniformly within this many rad (``<= 0.4``); 0 keeps ``slope_roll``/``slope_pitch``.
        dynamics_randomization: ``{parameter: relative half-width}`` over
            ``DYNAMICS_PARAMETERS``, drawn at every reset; ``None`` keeps the nominal robot.
        forward_weight: reward per m/s of forward velocity.
        drift_weight: penalty per m/s of lateral velocity.
        energy_weight: penalty per W of mechanical power.
        tilt_weight: penalty per rad² of torso tilt relative to the slope.
        alive_bonus: reward per step while not fallen.
        min_height: fall rule torso height, m.
        max_tilt: fall rule roll/pitch, rad.
        width: rendered image width.
        height: rendered image height.

    Examples:
        >>> env = QuadrupedTGEnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.action_space.shape
        ((14,), (16,))
        >>> for _ in range(25):  # half a second of the plain trot
        ...     obs, reward, terminated, truncated, info = env.step(np.zeros(16, np.float32))
        >>> bool(terminated), bool(info["x"] > 0.0)
        (False, True)
        >>> env.close()
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        *,
        render_mode: str | None = None,
        terrain: str = "flat",
        slope_roll: float = 0.0,
        slope_pitch: float = 0.0,
        gait_period: float = 0.3,
        step_length: float = 0.06,
        step_height: float = 0.05,
        stance_height: float = 0.27,
        max_shift: tuple[float, float, float] = (0.04, 0.04, 0.03),
        max_step_length_change: float = 0.04,
        control_frequency: int = 50,
        sim_frequency: int = 1000,
        kp: float = 150.0,
        kd: float = 4.0,
        torque_limit: float = 33.5,
        friction: float = 1.0,
        init_noise: float = 0.02,
        slope_range: float = 0.0,
        dynamics_randomization: dict[str, float] | None = None,
        forward_weight: float = 1.0,
        drift_weight: float = 0.5,
        energy_weight: float = 0.001,
        tilt_weight: float = 1.0,
        alive_bonus: float = 0.0,
        min_height: float = QUADRUPED_MIN_HEIGHT,
        max_tilt: float = QUADRUPED_MAX_TILT,
        width: int = 320,
        height: int = 240,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; valid choices: None, 'rgb_array'"
            )
        check_choice("terrain", terrain, TERRAINS)
        if terrain == "flat" and (slope_roll != 0.0 or slope_pitch != 0.0):
            raise ValueError(
                "slope_roll/slope_pitch must be 0 on terrain='flat'; use terrain='slope' "
                f"(valid choices: {', '.join(map(repr, TERRAINS))})"
            )
        self._check_slope(slope_roll, slope_pitch)
        slope_range = check_range("slope_range (rad)", slope_range, 0.0, _MAX_SLOPE)
        if slope_range > 0 and terrain != "slope":
            raise ValueError(
                f"slope_range ({slope_range!r}) needs terrain='slope' "
                f"(valid choices: {', '.join(map(repr, TERRAINS))})"
            )
        randomization = dict(dynamics_randomization or {})
        unknown = sorted(set(randomization) - set(DYNAMICS_PARAMETERS))
        if unknown:
            raise ValueError(
                f"unknown dynamics_randomization entries {unknown}; valid choices: "
                f"{', '.join(map(repr, DYNAMICS_PARAMETERS))}"
            )
        randomization = {
            name: check_range(f"dynamics_randomization[{name!r}]", w, 0.0, 1.0, open_high=True)
            for name, w in randomization.items()
        }
        control_frequency = check_int("control_frequency (Hz)", control_frequency, 1)
        sim_frequency = check_int("sim_frequency (Hz)", sim_frequency, 1)
        width, height = check_int("width", width, 1), check_int("height", height, 1)
        weights = {
            "forward_weight": forward_weight,
            "drift_weight": drift_weight,
            "energy_weight": energy_weight,
            "tilt_weight": tilt_weight,
            "alive_bonus": alive_bonus,
        }
        for name, value in weights.items():
            check_range(name, value, -np.inf, np.inf, open_low=True, open_high=True)
        # 0 would end every episode at its first step (any tilt is > 0)
        check_range("max_tilt (rad)", max_tilt, 0.0, np.pi, open_low=True)
        positive = {
            "gait_period": gait_period,
            "step_height": step_height,
            "stance_height": stance_height,
            "control_frequency": control_frequency,
            "sim_frequency": sim_frequency,
            "kp": kp,
            "torque_limit": torque_limit,
        }
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        non_negative = {
            "step_length": step_length,
            "max_step_length_change": max_step_length_change,
            "kd": kd,
            "friction": friction,
            "init_noise": init_noise,
            "min_height": min_height,
            "max_tilt": max_tilt,
        }
        for name, value in non_negative.items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if len(max_shift) != 3 or any(s < 0 for s in max_shift):
            raise ValueError(f"max_shift must be three values >= 0 (x, y, z), got {max_shift!r}")
        if sim_frequency % control_frequency:
            raise ValueError(
                f"sim_frequency ({sim_frequency}) must be a multiple of "
                f"control_frequency ({control_frequency})"
            )
        if not 0.15 <= stance_height <= 0.36:
            raise ValueError(f"stance_height must be within [0.15, 0.36] m, got {stance_height!r}")

        self.render_mode = render_mode
        self.terrain = terrain
        self.slope = np.array([float(slope_roll), float(slope_pitch)])
        self.gait_period = float(gait_period)
        self.step_length = float(step_length)
        self.step_height = float(step_height)
        self.stance_height = float(stance_height)
        self.max_shift = np.asarray(max_shift, dtype=np.float64)
        self.max_step_length_change = float(max_step_length_change)
        self.sim_dt = 1.0 / sim_frequency
        self.n_substeps = sim_frequency // control_frequency
        self.dt = self.sim_dt * self.n_substeps
        self.kp, self.kd, self.torque_limit = float(kp), float(kd), float(torque_limit)
        self.init_noise = float(init_noise)
        self.slope_range = float(slope_range)
        self.dynamics_randomization = {k: float(w) for k, w in randomization.items() if w > 0}
        self.dynamics_scales = dict.fromkeys(DYNAMICS_PARAMETERS, 1.0)
        self._nominal_kp, self._nominal_kd = float(kp), float(kd)
        self._nominal_torque_limit, self._nominal_friction = float(torque_limit), float(friction)
        self.weights = {
            "forward": float(forward_weight),
            "drift": float(drift_weight),
            "energy": float(energy_weight),
            "tilt": float(tilt_weight),
            "alive": float(alive_bonus),
        }
        self.min_height, self.max_tilt = float(min_height), float(max_tilt)
        self.width, self.height = int(width), int(height)

        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(16,), dtype=np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(14,), dtype=np.float32)

        self._client = p.connect(p.DIRECT)
        self._setup_world(friction)
        self._time = 0.0
        self._params = np.zeros((4, 4))

    # ------------------------------------------------------------------ set-up
    @staticmethod
    def _check_slope(roll: float, pitch: float) -> None:
        if not (abs(roll) <= _MAX_SLOPE and abs(pitch) <= _MAX_SLOPE):
            raise ValueError(
                f"slope_roll and slope_pitch must be within [-{_MAX_SLOPE}, {_MAX_SLOPE}] rad, "
                f"got ({roll!r}, {pitch!r})"
            )

    def _setup_world(self, friction: float) -> None:
        cid = self._client
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setTimeStep(self.sim_dt, physicsClientId=cid)
        self._plane = p.loadURDF("plane.urdf", physicsClientId=cid)
        self._robot = p.loadURDF("a1/a1.urdf", [0, 0, 0.5], physicsClientId=cid)
        names = [
            p.getJointInfo(self._robot, j, physicsClientId=cid)[1].decode()
            for j in range(p.getNumJoints(self._robot, physicsClientId=cid))
        ]
        self._joints = [
            names.index(f"{leg}_{part}_joint")
            for leg in LEG_NAMES
            for part in ("hip", "upper", "lower")
        ]
        self._toes = [names.index(f"{leg}_toe_fixed") for leg in LEG_NAMES]
        info = [p.getJointInfo(self._robot, j, physicsClientId=cid) for j in self._joints]
        self._q_low = np.array([i[8] for i in info])
        self._q_high = np.array([i[9] for i in info])
        # Leg geometry from the URDF at the zero pose, in the base (inertial) frame:
        # the abduction joint (hip), the thigh joint's lateral offset, link lengths.
        for j in self._joints:
            p.resetJointState(self._robot, j, 0.0, 0.0, physicsClientId=cid)
        p.resetBasePositionAndOrientation(self._robot, [0, 0, 0], [0, 0, 0, 1], physicsClientId=cid)
        frames = {
            j: np.array(p.getLinkState(self._robot, j, physicsClientId=cid)[4])
            for j in self._joints + self._toes
        }
        hips = np.array([frames[j] for j in self._joints[0::3]])
        thighs = np.array([frames[j] for j in self._joints[1::3]])
        knees = np.array([frames[j] for j in self._joints[2::3]])
        toes = np.array([frames[j] for j in self._toes])
        self._hip_pos = hips  # [4, 3]
        self._lateral = thighs[:, 1] - hips[:, 1]  # signed, [4]
        self._l1 = float(np.linalg.norm(knees - thighs, axis=-1).mean())
        self._l2 = float(np.linalg.norm(toes - knees, axis=-1).mean())
        self._toe_radius = float(
            p.getCollisionShapeData(self._robot, self._toes[0], physicsClientId=cid)[0][3][0]
        )
        # The default motors are velocity motors that would fight the torque PD.
        p.setJointMotorControlArray(
            self._robot, self._joints, p.VELOCITY_CONTROL, forces=[0.0] * 12, physicsClientId=cid
        )
        p.changeDynamics(self._plane, -1, lateralFriction=friction, physicsClientId=cid)
        for toe in self._toes:
            p.changeDynamics(self._robot, toe, lateralFriction=friction, physicsClientId=cid)
        self._links = list(range(-1, p.getNumJoints(self._robot, physicsClientId=cid)))
        self._nominal_masses = [
            p.getDynamicsInfo(self._robot, link, physicsClientId=cid)[0] for link in self._links
        ]
        # A pristine snapshot restored at every reset: clears contact caches too,
        # so that seeded episodes are reproducible.
        self._snapshot = p.saveState(physicsClientId=cid)

    # ------------------------------------------------------------------ kinematics
    def leg_inverse_kinematics(self, feet: np.ndarray) -> np.ndarray:
        """Joint angles putting each foot at a position in its hip frame.

        Closed form for an abduction + thigh + calf leg with the knee pointing
        backwards (calf angle < 0); unreachable targets are pulled to the
        nearest reachable point.

        Args:
            feet: foot positions ``[..., 4, 3]`` (x forward, y left, z up; m) relative
                to each leg's abduction joint, in torso axes, legs FR, FL, RR, RL.

        Returns:
            Joint angles ``[..., 4, 3]`` (abduction, thigh, calf), rad.

        Examples:
            >>> env = QuadrupedTGEnv()
            >>> feet = np.zeros((4, 3))
            >>> feet[:, 1], feet[:, 2] = env._lateral, -0.27  # under the thighs
            >>> q = env.leg_inverse_kinematics(feet)
            >>> np.round(q[0], 2)
            array([ 0.  ,  0.83, -1.66])
            >>> env.close()
        """
        x, y, z = feet[..., 0], feet[..., 1], feet[..., 2]
        lat, l1, l2 = self._lateral, self._l1, self._l2
        # Abduction: rotate about x so that the foot lies in the thigh's sagittal plane.
        z_sag = -np.sqrt(np.maximum(y**2 + z**2 - lat**2, 1e-6))
        q_abd = np.arctan2(z, y) - np.arctan2(z_sag, lat)
        # Planar 2R in the sagittal plane; a positive thigh angle swings the foot back.
        cos_knee = (x**2 + z_sag**2 - l1**2 - l2**2) / (2 * l1 * l2)
        q_knee = -np.arccos(np.clip(cos_knee, -1.0, 1.0))
        q_thigh = np.arctan2(-x, -z_sag) - np.arctan2(l2 * np.sin(q_knee), l1 + l2 * np.cos(q_knee))
        return np.stack([q_abd, q_thigh, q_knee], axis=-1)

    def foot_targets(self, t: float | np.ndarray, params: np.ndarray | None = None) -> np.ndarray:
        """Trajectory-generator foot positions at time ``t`` for TG parameters ``params``.

        Args:
            t: time (s) since the episode start, scalar or array ``[T]``.
            params: per-leg ``[x_shift, y_shift, z_shift, step_length]`` in metres,
                shape ``[4, 4]``; ``None`` = nominal (no shift, nominal step length).

        Returns:
            Foot positions in the hip frames, ``[..., 4, 3]``.

        Examples:
            >>> env = QuadrupedTGEnv()
            >>> feet = env.foot_targets(0.0)
            >>> np.round(feet[:, 0], 3)  # FR/RL start their swing behind, FL/RR their stance ahead
            array([-0.03,  0.03,  0.03, -0.03])
            >>> env.close()
        """
        if params is None:
            params = self._nominal_params()
        phi = 2 * np.pi * np.asarray(t, dtype=np.float64)[..., None] / self.gait_period
        phi = phi + _TROT_OFFSETS
        lift = self.step_height * np.maximum(np.sin(phi), 0.0)
        x = params[:, 0] - 0.5 * params[:, 3] * np.cos(phi)
        y = self._lateral + params[:, 1] + 0.0 * phi
        z = -self.stance_height + params[:, 2] + lift
        return np.stack([x, y, z], axis=-1)

    def _nominal_params(self) -> np.ndarray:
        params = np.zeros((4, 4))
        params[:, 3] = self.step_length
        return params

    def action_to_params(self, action: np.ndarray) -> np.ndarray:
        """Map a normalised action ``[16]`` to TG parameters ``[4, 4]`` in metres.

        Args:
            action: modulations in ``[-1, 1]`` (layout ``QUADRUPED_ACTION_LAYOUT``).

        Returns:
            Per-leg ``[x_shift, y_shift, z_shift, step_length]``.

        Examples:
            >>> env = QuadrupedTGEnv()
            >>> env.action_to_params(np.zeros(16))[0].tolist()
            [0.0, 0.0, 0.0, 0.06]
            >>> env.close()
        """
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(4, 4), -1.0, 1.0)
        params = self._nominal_params()
        params[:, :3] = a[:, :3] * self.max_shift
        params[:, 3] += a[:, 3] * self.max_step_length_change
        return params

    # ------------------------------------------------------------------ gym API
    def _slope_frame(self) -> np.ndarray:
        quat = p.getQuaternionFromEuler([self.slope[0], self.slope[1], 0.0])
        return np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        unknown = set(options) - {"slope_roll", "slope_pitch"}
        if unknown:
            raise ValueError(
                f"unknown reset options {sorted(unknown)}; valid: 'slope_pitch', 'slope_roll'"
            )
        if options and self.terrain != "slope":
            raise ValueError("slope options need terrain='slope'")
        if self.slope_range > 0:
            self.slope = self.np_random.uniform(-self.slope_range, self.slope_range, size=2)
        if options:
            roll = float(options.get("slope_roll", self.slope[0]))
            pitch = float(options.get("slope_pitch", self.slope[1]))
            self._check_slope(roll, pitch)
            self.slope = np.array([roll, pitch])
        cid, robot = self._client, self._robot
        p.restoreState(self._snapshot, physicsClientId=cid)
        if self.dynamics_randomization:
            self._randomize_dynamics()
        slope_quat = p.getQuaternionFromEuler([self.slope[0], self.slope[1], 0.0])
        p.resetBasePositionAndOrientation(self._plane, [0, 0, 0], slope_quat, physicsClientId=cid)

        self._time = 0.0
        self._params = self._nominal_params()
        q0 = self.leg_inverse_kinematics(self.foot_targets(0.0, self._params)).reshape(12)
        q0 = q0 + self.np_random.uniform(-self.init_noise, self.init_noise, size=12)
        for j, q in zip(self._joints, q0):
            p.resetJointState(robot, j, q, 0.0, physicsClientId=cid)
        # Stand the torso, aligned with the ground, with the lowest toe touching it.
        p.resetBasePositionAndOrientation(robot, [0, 0, 0], slope_quat, physicsClientId=cid)
        rot = self._slope_frame()
        toes = np.array([p.getLinkState(robot, t, physicsClientId=cid)[4] for t in self._toes])
        normal = rot[:, 2]
        base = normal * (self._toe_radius + 1e-3 - (toes @ normal).min())
        p.resetBasePositionAndOrientation(robot, base.tolist(), slope_quat, physicsClientId=cid)
        p.resetBaseVelocity(robot, [0, 0, 0], [0, 0, 0], physicsClientId=cid)
        self._last_pos = base
        obs = self._observe()
        return obs, self._info(0.0)

    def _randomize_dynamics(self) -> None:
        """Draw this episode's ``dynamics_scales`` (in ``DYNAMICS_PARAMETERS`` order) and
        apply them to the nominal robot."""
        cid, robot = self._client, self._robot
        for name in DYNAMICS_PARAMETERS:
            width = self.dynamics_randomization.get(name, 0.0)
            self.dynamics_scales[name] = (
                float(self.np_random.uniform(1 - width, 1 + width)) if width else 1.0
            )
        mass, friction, strength = (self.dynamics_scales[k] for k in DYNAMICS_PARAMETERS)
        for link, nominal in zip(self._links, self._nominal_masses):
            p.changeDynamics(robot, link, mass=nominal * mass, physicsClientId=cid)
        lateral = self._nominal_friction * friction
        p.changeDynamics(self._plane, -1, lateralFriction=lateral, physicsClientId=cid)
        for toe in self._toes:
            p.changeDynamics(robot, toe, lateralFriction=lateral, physicsClientId=cid)
        self.kp, self.kd = self._nominal_kp * strength, self._nominal_kd * strength
        self.torque_limit = self._nominal_torque_limit * strength

    def _observe(self) -> np.ndarray:
        cid = self._client
        pos, quat = p.getBasePositionAndOrientation(self._robot, physicsClientId=cid)
        lin, ang = p.getBaseVelocity(self._robot, physicsClientId=cid)
        rpy = p.getEulerFromQuaternion(quat)
        rot = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
        height = float(np.asarray(pos) @ self._slope_frame()[:, 2])
        phase = 2 * np.pi * self._time / self.gait_period
        return np.concatenate(
            [
                rpy,
                rot.T @ np.asarray(lin),
                rot.T @ np.asarray(ang),
                self.slope,
                [height, np.sin(phase), np.cos(phase)],
            ]
        ).astype(np.float32)

    def _info(self, energy: float) -> dict[str, Any]:
        pos, _ = p.getBasePositionAndOrientation(self._robot, physicsClientId=self._client)
        return {"x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2]), "energy": energy}

    def _joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        states = p.getJointStates(self._robot, self._joints, physicsClientId=self._client)
        return np.array([s[0] for s in states]), np.array([s[1] for s in states])

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        cid, robot = self._client, self._robot
        action = checked_action(action, size=16, owner="QuadrupedTGEnv.step")
        self._params = self.action_to_params(action)
        energy = 0.0
        for _ in range(self.n_substeps):
            # Targets now and one sim step ahead give the feed-forward joint velocity.
            feet = self.foot_targets(np.array([self._time, self._time + self.sim_dt]), self._params)
            q_next = self.leg_inverse_kinematics(feet).reshape(2, 12)
            q_des = np.clip(q_next[0], self._q_low, self._q_high)
            dq_des = (q_next[1] - q_next[0]) / self.sim_dt
            q, dq = self._joint_state()
            tau = self.kp * (q_des - q) + self.kd * (dq_des - dq)
            tau = np.clip(tau, -self.torque_limit, self.torque_limit)
            p.setJointMotorControlArray(
                robot, self._joints, p.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=cid
            )
            p.stepSimulation(physicsClientId=cid)
            self._time += self.sim_dt
            energy += float(np.abs(tau * dq).sum()) * self.sim_dt
        obs = self._observe()
        terminated = bool(
            obs[_HEIGHT] < self.min_height
            or abs(obs[_ROLL]) > self.max_tilt
            or abs(obs[_PITCH]) > self.max_tilt
        )
        pos = np.asarray(p.getBasePositionAndOrientation(robot, physicsClientId=cid)[0])
        rot = self._slope_frame()
        delta = pos - self._last_pos
        self._last_pos = pos
        w = self.weights
        tilt = float(((obs[:2] - self.slope) ** 2).sum())
        reward = (
            w["forward"] * float(delta @ rot[:, 0]) / self.dt
            - w["drift"] * abs(float(delta @ rot[:, 1])) / self.dt
            - w["energy"] * energy / self.dt
            - w["tilt"] * tilt
            + w["alive"]
        )
        return obs, float(reward), terminated, False, self._info(energy)

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        cid = self._client
        pos, _ = p.getBasePositionAndOrientation(self._robot, physicsClientId=cid)
        view = p.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=pos,
            distance=1.0,
            yaw=60.0,
            pitch=-25.0,
            roll=0.0,
            upAxisIndex=2,
            physicsClientId=cid,
        )
        proj = p.computeProjectionMatrixFOV(
            fov=60.0,
            aspect=self.width / self.height,
            nearVal=0.05,
            farVal=20.0,
            physicsClientId=cid,
        )
        _, _, rgba, _, _ = p.getCameraImage(
            self.width,
            self.height,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=p.ER_TINY_RENDERER,
            physicsClientId=cid,
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[..., :3].copy()

    def close(self) -> None:
        if self._client >= 0:
            p.disconnect(physicsClientId=self._client)
            self._client = -1

    def __del__(self) -> None:
        # Free the PyBullet server of an env that was never closed.
        try:
            self.close()
        except Exception:
            pass
