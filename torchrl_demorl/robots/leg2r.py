"""Planar 2R leg tracking a semi-elliptical foot path (MuJoCo), after the paper's test bench.

The hardware experiment of M-DeMoRL (Mishra et al., ICRA 2022, Sec. "Hardware
training and transfer") trains a torque-controlled two-link quadruped leg, hip
fixed on a bench, to track a fixed elliptical end-foot trajectory at 500 Hz with
the reward ``0.8 exp(-|p - p_d|^2) + 0.2 exp(-|v - v_d|^2)``. This module is the
simulated counterpart.
"""

from __future__ import annotations

import os
import sys
from importlib import resources
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import torch

from torchrl_demorl.robots._actions import checked_action
from torchrl_demorl.validation import check_bool, check_choice, check_int, check_range

__all__ = [
    "Leg2REnv",
    "Leg2RTermination",
    "leg2r_reward",
    "leg2r_termination",
    "LEG2R_OBS_LAYOUT",
    "LEG2R_TRACKING_LAYOUT",
]

#: Name of each entry of the observation vector, in order (SI units: rad, rad/s, m, m/s).
LEG2R_OBS_LAYOUT = (
    "hip_angle",
    "knee_angle",
    "hip_velocity",
    "knee_velocity",
    "foot_x",
    "foot_z",
    "foot_vx",
    "foot_vz",
    "desired_x",
    "desired_z",
    "desired_vx",
    "desired_vz",
)
#: Entries appended to ``LEG2R_OBS_LAYOUT`` with ``tracking_features=True``: the tracking
#: error ``desired - actual`` in the reward's units (``position_scale`` and
#: ``velocity_scale``), and the gait phase.
LEG2R_TRACKING_LAYOUT = (
    "error_x",
    "error_z",
    "error_vx",
    "error_vz",
    "sin_phase",
    "cos_phase",
)


def _pair(name: str, value) -> tuple[float, float]:
    """Two finite numbers (a point or semi-axes in the leg's plane, metres)."""
    try:
        x, z = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair of numbers (metres), got {value!r}") from None
    if not (np.isfinite(x) and np.isfinite(z)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x, z


def _check_range(name: str, value, *, low_bound: float = 0.0) -> tuple[float, float]:
    """Validate a ``(low, high)`` range with ``low_bound <= low <= high``."""
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a (low, high) pair of numbers, got {value!r}") from None
    if not (low_bound <= low <= high):
        raise ValueError(f"{name} must satisfy {low_bound} <= low <= high, got {value!r}")
    return low, high


def _glfw_without_display() -> bool:
    """Whether MuJoCo picked GLFW (its default) on a Linux machine without a display.

    MuJoCo chooses its OpenGL back-end once, when first imported (torchrl imports
    it), from ``MUJOCO_GL``; GLFW cannot open a context headless and a second try
    aborts the process.
    """
    module = getattr(getattr(mujoco, "GLContext", None), "__module__", "") or ""
    return (
        sys.platform.startswith("linux")
        and module.endswith("glfw")
        and not os.environ.get("DISPLAY")
    )


class _EGLRenderer:
    """Minimal offscreen renderer on an EGL context (used where MuJoCo picked GLFW headless)."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int) -> None:
        try:
            from mujoco.egl import GLContext
        except ImportError as err:  # PyOpenGL already bound to another platform, no libEGL, ...
            raise RuntimeError(
                "no display and no EGL for MuJoCo rendering; set MUJOCO_GL=egl or osmesa "
                f"before mujoco is first imported ({err})"
            ) from err
        self._ctx = GLContext(width, height)
        self._ctx.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=1000)
        self._option, self._perturb = mujoco.MjvOption(), mujoco.MjvPerturb()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "side")
        self._mjr = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._pixels = np.empty((height, width, 3), dtype=np.uint8)

    def render(self, model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
        self._ctx.make_current()
        mujoco.mjv_updateScene(
            model, data, self._option, self._perturb, self._camera,
            mujoco.mjtCatBit.mjCAT_ALL, self._scene,
        )  # fmt: skip
        mujoco.mjr_render(self._rect, self._scene, self._mjr)
        mujoco.mjr_readPixels(self._pixels, None, self._rect, self._mjr)
        return np.flipud(self._pixels).copy()  # OpenGL rows run bottom-up

    def close(self) -> None:
        self._mjr.free()
        self._ctx.free()


def leg2r_termination(
    observation: torch.Tensor, action: torch.Tensor, next_observation: torch.Tensor
) -> torch.Tensor:
    """Termination function of :class:`Leg2REnv`: the leg never terminates.

    The episode only ends by time-limit truncation, so a world model should never
    predict a termination.

    Args:
        observation: observations, shape ``[..., 12]`` (unused).
        action: actions, shape ``[..., 2]`` (unused).
        next_observation: next observations, shape ``[..., 12]``.

    Returns:
        A boolean tensor of shape ``[..., 1]``, all ``False``, on ``next_observation``'s device.

    Examples:
        >>> import torch
        >>> leg2r_termination(torch.zeros(5, 12), torch.zeros(5, 2), torch.zeros(5, 12)).shape
        torch.Size([5, 1])
        >>> bool(leg2r_termination(None, None, torch.zeros(3, 4, 12)).any())
        False
    """
    return torch.zeros(
        (*next_observation.shape[:-1], 1), dtype=torch.bool, device=next_observation.device
    )


class Leg2RTermination:
    """Termination function of a :class:`Leg2REnv` built with ``max_tracking_error``.

    An episode ends when the foot is farther than ``max_tracking_error`` (m) from the
    desired point, read from the next observation as the env does; with ``None`` it never
    ends (:func:`leg2r_termination`).

    Args:
        max_tracking_error: the env's ``max_tracking_error`` (m), or ``None``.

    Examples:
        >>> import torch
        >>> nxt = torch.zeros(3, 18)
        >>> nxt[1, 4] = 0.08  # 8 cm ahead of the desired point
        >>> Leg2RTermination(0.06)(None, None, nxt).squeeze(-1).tolist()
        [False, True, False]
        >>> bool(Leg2RTermination(None)(None, None, nxt).any())
        False
    """

    def __init__(self, max_tracking_error: float | None) -> None:
        if max_tracking_error is not None:
            max_tracking_error = check_range(
                "max_tracking_error (m)", max_tracking_error, 0.0, np.inf, open_low=True
            )
        self.max_tracking_error = max_tracking_error

    def __call__(
        self, observation: torch.Tensor, action: torch.Tensor, next_observation: torch.Tensor
    ) -> torch.Tensor:
        if self.max_tracking_error is None:
            return leg2r_termination(observation, action, next_observation)
        error = next_observation[..., 4:6] - next_observation[..., 8:10]
        return error.norm(dim=-1, keepdim=True) > self.max_tracking_error

    @classmethod
    def from_env_kwargs(cls, env_kwargs: dict) -> Leg2RTermination:
        """The termination of a :class:`Leg2REnv` built with ``env_kwargs``."""
        return cls(env_kwargs.get("max_tracking_error"))

    def __repr__(self) -> str:
        return f"Leg2RTermination(max_tracking_error={self.max_tracking_error})"


def leg2r_reward(
    observation: np.ndarray, *, position_scale: float = 100.0, velocity_scale: float = 10.0
) -> np.ndarray:
    """The paper's tracking reward of :class:`Leg2REnv`, from (next) observations alone.

    ``0.8 exp(-|p - p_d|^2) + 0.2 exp(-|v - v_d|^2)`` with positions in
    ``1 / position_scale`` m and velocities in ``1 / velocity_scale`` m/s (see
    :class:`Leg2REnv` for why). A function of the observation only, so the training
    side of a robot link computes it from the states the robot sends.

    Args:
        observation: observations ``[..., 12]`` (layout ``LEG2R_OBS_LAYOUT``).

    Keyword Args:
        position_scale: factor from metres to the reward's position unit.
        velocity_scale: factor from m/s to the reward's velocity unit.

    Returns:
        Rewards ``[...]``.

    Examples:
        >>> obs = np.zeros((3, 12))
        >>> leg2r_reward(obs).tolist()
        [1.0, 1.0, 1.0]
    """
    obs = np.asarray(observation, dtype=np.float64)
    pos_err = position_scale * (obs[..., 4:6] - obs[..., 8:10])
    vel_err = velocity_scale * (obs[..., 6:8] - obs[..., 10:12])
    return 0.8 * np.exp(-(pos_err**2).sum(-1)) + 0.2 * np.exp(-(vel_err**2).sum(-1))


class Leg2REnv(gym.Env):
    """Torque-controlled planar 2R leg, hip fixed in the air, tracking a semi-ellipse.

    **Robot** (MJCF in ``assets/leg2r.xml``): a small Stoch-like quadruped leg.
    Thigh 0.15 m, 0.20 kg; shank 0.15 m, 0.10 kg (the knee motor sits at the hip,
    so the shank is light). Hip range [-pi/2, pi/2] rad, knee range [-2.6, 0] rad
    (knee <= 0: the knee points forward). Motors: 3 N·m peak torque, rotor/gearbox
    inertia (armature) 5e-4 kg·m², viscous damping 0.01 N·m·s/rad, dry friction
    0.005 N·m. Frame: x forward, z up, origin at the hip; joint angles are measured
    from the downward vertical, positive swings the foot forward.

    **Control**: one MuJoCo step of 2 ms per env step (500 Hz torque control, as on
    the hardware). ``action`` in ``[-1, 1]^2`` is (hip, knee) torque as a fraction of
    the 3 N·m limit (scaled by the motor strength under domain randomisation).

    **Desired path**: a semi-ellipse with centre ``c``, semi-axes ``(a, b)`` and
    period ``T``. With phase ``phi = 2 pi t / T``::

        x_d = c_x - a cos(phi),   z_d = c_z + b max(sin(phi), 0)

    i.e. a swing that lifts the foot along the upper half-ellipse (moving forward)
    and a stance along the flat chord (moving back); ``x_d`` is smooth throughout.

    **Observation** (float32, 12 entries, SI units; see ``LEG2R_OBS_LAYOUT``):
    ``[q_hip, q_knee, dq_hip, dq_knee, foot_x, foot_z, foot_vx, foot_vz,
    desired_x, desired_z, desired_vx, desired_vz]``. The foot state is computed by
    forward kinematics from the (possibly noisy) joint readings, as on hardware
    where only the joint encoders are measured. The desired state fixes the gait
    phase, so the observation is Markov.

    **Reward** (exactly the paper's form, computed from the next observation)::

        r = 0.8 exp(-|p - p_d|^2) + 0.2 exp(-|v - v_d|^2)

    with ``p`` in centimetres and ``v`` in decimetres per second by default
    (``position_scale=100``, ``velocity_scale=10`` from SI). Why: in metres the
    exponent of a 1 cm error is 1e-4 and the reward is ~1 for any pose near the
    path, so it cannot tell tracking from hanging still. The units are chosen so
    that one unit is a meaningful error for this path: 1 cm against 4-6 cm
    semi-axes, 0.1 m/s against foot speeds of up to ~0.75 m/s. With cm/s the
    velocity term would be ~0 for any realistic controller (a 5 cm/s error gives
    e^-25), so it would stop shaping the reward.

    **Episodes** never terminate (a hanging leg cannot fall); they end by
    truncation (``max_episode_steps``, 1000 steps = 2 s by default in the
    registered ``torchrl_demorl/Leg2R-v0``).

    **The registered tasks.** ``torchrl_demorl/Leg2R-v0`` is this class's defaults: the
    policy at 500 Hz, actions over the motors' full 3 N·m, the reward in cm and dm/s. No
    learner tracked with it (SAC: 47 of 1,000 after 10,000 steps; issue 32).
    ``torchrl_demorl/Leg2R-v1`` (``registration.LEG2R_V1_KWARGS``) is the learnable task,
    each choice measured (``benchmarks/leg2r_design.py``, ``benchmarks/results/leg2r_v1``):

    - *policy at 100 Hz* (``control_substeps=5``), the 500 Hz torque loop underneath. The PD
      reference tracks within 0.22 cm at 100 Hz (0.08 at 500 Hz, 0.67 at 50 Hz), a 4x margin
      under the 1 cm target; SAC's discount 0.99 then spans 1 s (two gait periods), not 0.2 s.
    - *1 N·m action range* (``max_torque=1.0``): the PD reference's 95th-percentile torques
      are 0.5 N·m (hip) and 0.12 N·m (knee); over 3 N·m random and early actions slam the
      light leg into its joint limits.
    - *tracking features* (``tracking_features=True``): the error in the reward's units and
      the phase, which a network would otherwise form from inputs 100x smaller.
    - *reward unit 3 cm* (``position_scale=100/3``, ``velocity_scale=10/3``): chosen by the
      design's rule on diagnostic seeds. With 1 cm, SAC ended at 12.7 and 13.1 cm after
      8,000 interactions, worse than zero torque (10.2 cm): random actions leave the foot 16 cm
      from the path, where a 1 cm kernel is 0. With 3 cm: 0.34 and 0.47 cm.
    - episodes of 1,000 interactions (10 s), never ended early. Reference state
      initialisation and early termination (``initial_phase="random"``,
      ``max_tracking_error``, DeepMimic's) were the design's second stage; they were not
      needed.

    **Domain randomisation** (``randomize=True``, off by default), drawn per episode
    at ``reset``: link masses and inertias scaled by ``mass_scale_range``, joint
    damping scaled by ``damping_scale_range``, dry friction drawn from
    ``frictionloss_range`` (N·m), motor torque scaled by ``motor_strength_range``;
    Gaussian sensor noise on joint angles (``angle_noise_std``, rad) and velocities
    (``velocity_noise_std``, rad/s) at every step.

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (MuJoCo offscreen renderer, side
            camera; needs OpenGL: the ``MUJOCO_GL`` back-end, or EGL directly where
            MuJoCo fell back to GLFW on a machine without a display).
        centre: ellipse centre ``(x, z)`` in metres, relative to the hip.
        semi_axes: ellipse semi-axes ``(a, b)`` in metres (x: half stride, z: lift).
        period: gait period in seconds.
        position_scale: factor from metres to the reward's position unit (100: cm).
        velocity_scale: factor from m/s to the reward's velocity unit (10: dm/s).
        init_noise: half-width of the uniform noise on the initial joint angles (rad)
            and velocities (rad/s) around the start of the path.
        randomize: whether to apply domain randomisation.
        mass_scale_range: range of the per-link mass scale.
        damping_scale_range: range of the per-joint damping scale.
        frictionloss_range: range of the per-joint dry friction, N·m.
        motor_strength_range: range of the per-motor torque scale.
        angle_noise_std: std of the joint angle sensor noise, rad.
        velocity_noise_std: std of the joint velocity sensor noise, rad/s.
        control_substeps: MuJoCo steps of 2 ms per env step, the torque held between them
            (1: the policy at 500 Hz; 5: at 100 Hz over the 500 Hz torque loop).
        max_torque: torque (N·m) at action ``±1``, one number or one per joint (hip, knee),
            at most the motors' 3 N·m peak.
        tracking_features: append ``LEG2R_TRACKING_LAYOUT`` to the observation: the
            tracking error ``p_d - p`` and ``v_d - v`` in the reward's units and the
            phase's sine and cosine.
        max_tracking_error: end the episode (``terminated``) once the foot is farther than
            this (m) from the desired point (``None``: never; :class:`Leg2RTermination`).
        initial_phase: where on the path an episode starts: ``"start"`` (phase 0) or
            ``"random"`` (a random phase, the foot on the path there).
        width: rendered image width in pixels.
        height: rendered image height in pixels.

    Examples:
        >>> env = Leg2REnv()
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape, env.action_space.shape
        ((12,), (2,))
        >>> total = 0.0
        >>> for _ in range(250):  # half a period under the PD baseline
        ...     obs, reward, terminated, truncated, info = env.step(env.pd_action(obs))
        ...     total += reward
        >>> total / 250 > 0.8, terminated
        (True, False)
        >>> q = env.inverse_kinematics(np.array([0.0, -0.22]))
        >>> np.allclose(env.forward_kinematics(q)[0], [0.0, -0.22])
        True
        >>> env.close()
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 500}

    #: Link lengths (thigh, shank) in metres; must match ``assets/leg2r.xml``.
    link_lengths = (0.15, 0.15)
    #: Peak motor torque in N·m; must match the actuators' gear in ``assets/leg2r.xml``.
    torque_limit = 3.0

    def __init__(
        self,
        *,
        render_mode: str | None = None,
        centre: tuple[float, float] = (0.0, -0.22),
        semi_axes: tuple[float, float] = (0.06, 0.04),
        period: float = 0.5,
        position_scale: float = 100.0,
        velocity_scale: float = 10.0,
        init_noise: float = 0.05,
        randomize: bool = False,
        mass_scale_range: tuple[float, float] = (0.8, 1.2),
        damping_scale_range: tuple[float, float] = (0.5, 2.0),
        frictionloss_range: tuple[float, float] = (0.0, 0.02),
        motor_strength_range: tuple[float, float] = (0.8, 1.2),
        angle_noise_std: float = 0.002,
        velocity_noise_std: float = 0.05,
        control_substeps: int = 1,
        max_torque: float | tuple[float, float] = 3.0,
        tracking_features: bool = False,
        max_tracking_error: float | None = None,
        initial_phase: str = "start",
        width: int = 480,
        height: int = 480,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; valid choices: None, 'rgb_array'"
            )
        period = check_range("period (seconds)", period, 0.0, np.inf, open_low=True, open_high=True)
        a, b = _pair("semi_axes", semi_axes)
        if not (a > 0 and b > 0):
            raise ValueError(f"semi_axes must both be > 0 (metres), got {semi_axes!r}")
        cx, cz = _pair("centre", centre)
        for name, value in (
            ("position_scale", position_scale),
            ("velocity_scale", velocity_scale),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        for name, value in (
            ("init_noise", init_noise),
            ("angle_noise_std", angle_noise_std),
            ("velocity_noise_std", velocity_noise_std),
        ):
            check_range(name, value, 0.0, np.inf, open_high=True)
        randomize = check_bool("randomize", randomize)
        control_substeps = check_int("control_substeps", control_substeps, 1)
        tracking_features = check_bool("tracking_features", tracking_features)
        shape = np.shape(max_torque)
        if shape not in ((), (1,), (2,)):
            raise ValueError(
                f"max_torque must be one number or one per joint (hip, knee), got {max_torque!r}"
            )
        max_torque = np.broadcast_to(np.asarray(max_torque, dtype=object), (2,))
        max_torque = np.array(
            [
                check_range(f"max_torque[{i}] (N·m)", t, 0.0, self.torque_limit, open_low=True)
                for i, t in enumerate(max_torque)
            ]
        )
        width, height = check_int("width", width, 1), check_int("height", height, 1)
        self._mass_range = _check_range("mass_scale_range", mass_scale_range, low_bound=1e-3)
        self._damping_range = _check_range("damping_scale_range", damping_scale_range)
        self._friction_range = _check_range("frictionloss_range", frictionloss_range)
        self._strength_range = _check_range(
            "motor_strength_range", motor_strength_range, low_bound=1e-3
        )
        self.centre = np.array([cx, cz])
        self.semi_axes = np.array([a, b])
        self.period = float(period)
        # The whole path must stay inside the annulus the leg can reach, away from
        # the singular straight-leg pose where IK and the PD baseline break down.
        l1, l2 = self.link_lengths
        phi = np.linspace(0.0, 2 * np.pi, 181)
        radii = np.linalg.norm(self._path(phi)[0], axis=-1)
        r_min, r_max = abs(l1 - l2) + 0.02, l1 + l2 - 0.02
        if radii.min() < r_min or radii.max() > r_max:
            raise ValueError(
                f"desired path (centre={centre!r}, semi_axes={semi_axes!r}) leaves the "
                f"reachable workspace: its distance to the hip must stay within "
                f"[{r_min:.3f}, {r_max:.3f}] m, got [{radii.min():.3f}, {radii.max():.3f}] m"
            )
        self.position_scale = float(position_scale)
        self.velocity_scale = float(velocity_scale)
        self.init_noise = float(init_noise)
        self.randomize = bool(randomize)
        self.angle_noise_std = float(angle_noise_std)
        self.velocity_noise_std = float(velocity_noise_std)
        self.control_substeps = control_substeps
        self.max_torque = max_torque
        self.tracking_features = tracking_features
        check_choice("initial_phase", initial_phase, ("start", "random"))
        self.initial_phase = initial_phase
        self.termination = Leg2RTermination(max_tracking_error)
        self.max_tracking_error = self.termination.max_tracking_error
        self.render_mode = render_mode
        self.width, self.height = int(width), int(height)

        xml = resources.files("torchrl_demorl.robots").joinpath("assets/leg2r.xml").read_text()
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        self._link_ids = [
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("thigh", "shank")
        ]
        self._foot_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "foot")
        self._target_mocap = self.model.body_mocapid[
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "target")
        ]
        # Nominal physical parameters, restored (then rescaled) at every reset.
        self._nominal = {
            "body_mass": self.model.body_mass.copy(),
            "body_inertia": self.model.body_inertia.copy(),
            "dof_damping": self.model.dof_damping.copy(),
            "dof_frictionloss": self.model.dof_frictionloss.copy(),
            "actuator_gear": self.model.actuator_gear.copy(),
        }
        self._motor_strength = np.ones(2)
        # The path's clock is MuJoCo's own time (data.time), so that a saved physics state
        # (mj_getState) carries it too (SimulatorReplay replays from any observation).
        self._start_time = 0.0  # the clock at the reset
        self._renderer = None
        #: Policy rate in Hz (the torque loop stays at 500 Hz underneath).
        self.control_rate = 1.0 / (self.dt * control_substeps)

        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        size = len(LEG2R_OBS_LAYOUT) + len(LEG2R_TRACKING_LAYOUT) * tracking_features
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(size,), dtype=np.float32)

    # ------------------------------------------------------------------ kinematics
    def _path(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Desired foot position and velocity at phase ``phi`` (any shape)."""
        (cx, cz), (a, b) = self.centre, self.semi_axes
        omega = 2 * np.pi / self.period
        sin, cos = np.sin(phi), np.cos(phi)
        swing = sin > 0
        pos = np.stack([cx - a * cos, cz + b * np.where(swing, sin, 0.0)], axis=-1)
        vel = np.stack([a * omega * sin, np.where(swing, b * omega * cos, 0.0)], axis=-1)
        return pos, vel

    def desired_state(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Desired foot position and velocity at time ``t`` (s) since the episode start.

        Args:
            t: time in seconds (scalar or array).

        Returns:
            ``(p_d, v_d)``, each of shape ``[..., 2]`` (m, m/s).

        Examples:
            >>> env = Leg2REnv(period=1.0)
            >>> p, v = env.desired_state(0.25)  # top of the swing
            >>> np.allclose(p, [0.0, -0.18]), np.allclose(v, [0.06 * 2 * np.pi, 0.0])
            (True, True)
        """
        return self._path(2 * np.pi * np.asarray(t, dtype=np.float64) / self.period)

    def forward_kinematics(
        self, q: np.ndarray, dq: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Foot position and velocity from joint angles and velocities.

        Args:
            q: joint angles ``[..., 2]`` (hip, knee), rad.
            dq: joint velocities ``[..., 2]``, rad/s (zeros if ``None``).

        Returns:
            ``(p, v)``: foot position (m) and velocity (m/s), each ``[..., 2]`` as (x, z).

        Examples:
            >>> env = Leg2REnv()
            >>> p, v = env.forward_kinematics(np.zeros(2), np.array([1.0, 0.0]))
            >>> np.round(p, 3), np.round(v, 3)
            (array([ 0. , -0.3]), array([0.3, 0. ]))
        """
        q = np.asarray(q, dtype=np.float64)
        dq = np.zeros_like(q) if dq is None else np.asarray(dq, dtype=np.float64)
        l1, l2 = self.link_lengths
        q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
        p = np.stack([l1 * np.sin(q1) + l2 * np.sin(q12), -l1 * np.cos(q1) - l2 * np.cos(q12)], -1)
        v = (self._jacobian(q) @ dq[..., None])[..., 0]
        return p, v

    def _jacobian(self, q: np.ndarray) -> np.ndarray:
        """Foot Jacobian d(x, z)/d(q_hip, q_knee), shape ``[..., 2, 2]``."""
        l1, l2 = self.link_lengths
        q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
        c1, c12, s1, s12 = np.cos(q1), np.cos(q12), np.sin(q1), np.sin(q12)
        row_x = np.stack([l1 * c1 + l2 * c12, l2 * c12], -1)
        row_z = np.stack([l1 * s1 + l2 * s12, l2 * s12], -1)
        return np.stack([row_x, row_z], -2)

    def inverse_kinematics(
        self, p: np.ndarray, v: np.ndarray | None = None
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Joint angles (and velocities) that put the foot at ``p`` (moving at ``v``).

        Uses the knee-forward branch (``q_knee <= 0``) that matches the joint limits.
        Points out of reach are clamped to the nearest reachable radius.

        Args:
            p: foot positions ``[..., 2]`` as (x, z) in metres, relative to the hip.
            v: optional foot velocities ``[..., 2]`` in m/s.

        Returns:
            ``q`` of shape ``[..., 2]`` (rad), or ``(q, dq)`` when ``v`` is given.

        Examples:
            >>> env = Leg2REnv()
            >>> q, dq = env.inverse_kinematics(np.array([0.05, -0.2]), np.array([0.1, 0.0]))
            >>> p, v = env.forward_kinematics(q, dq)
            >>> np.allclose(p, [0.05, -0.2]), np.allclose(v, [0.1, 0.0]), bool(q[1] < 0)
            (True, True, True)
        """
        p = np.asarray(p, dtype=np.float64)
        l1, l2 = self.link_lengths
        x, z = p[..., 0], p[..., 1]
        cos_knee = (x**2 + z**2 - l1**2 - l2**2) / (2 * l1 * l2)
        knee = -np.arccos(np.clip(cos_knee, -1.0, 1.0))
        hip = np.arctan2(x, -z) - np.arctan2(l2 * np.sin(knee), l1 + l2 * np.cos(knee))
        q = np.stack([hip, knee], -1)
        if v is None:
            return q
        dq = np.linalg.solve(self._jacobian(q), np.asarray(v, dtype=np.float64)[..., None])[..., 0]
        return q, dq

    @property
    def pd_gains(self) -> tuple[float, float]:
        """``(kp, kd)`` of the PD reference at this env's policy rate.

        The best mean foot error of a grid (kp 2-40 N·m/rad, kd 0.05-0.6 N·m·s/rad) with
        a 1 N·m torque range, per ``control_substeps`` (``python benchmarks/leg2r.py pd``):
        a joint PD with held torques turns unstable at high gains as the rate falls (the
        light shank first). Other substep counts take the nearest measured one's gains.
        """
        measured = {1: (40.0, 0.6), 2: (40.0, 0.6), 5: (20.0, 0.2), 10: (8.0, 0.1)}
        nearest = min(measured, key=lambda k: abs(k - self.control_substeps))
        return measured[nearest]

    def pd_action(
        self, observation: np.ndarray, *, kp: float | None = None, kd: float | None = None
    ) -> np.ndarray:
        """Joint-space PD baseline on the IK of the desired state in ``observation``.

        ``tau = kp (q_d - q) + kd (dq_d - dq)``, normalised by ``max_torque`` and
        clipped to ``[-1, 1]``. A pure function of the observation, so it can also be
        used as a scripted policy on batches.

        Args:
            observation: observations ``[..., 12]`` or more (layout ``LEG2R_OBS_LAYOUT``,
                then ``LEG2R_TRACKING_LAYOUT``).
            kp: proportional gain, N·m/rad (``None``: :attr:`pd_gains`).
            kd: derivative gain, N·m·s/rad (``None``: :attr:`pd_gains`).

        Returns:
            Normalised actions ``[..., 2]`` (float32).

        Examples:
            >>> env = Leg2REnv()
            >>> obs, _ = env.reset(seed=1)
            >>> env.pd_action(obs).shape
            (2,)
        """
        obs = np.asarray(observation, dtype=np.float64)
        kp = self.pd_gains[0] if kp is None else kp
        kd = self.pd_gains[1] if kd is None else kd
        q_d, dq_d = self.inverse_kinematics(obs[..., 8:10], obs[..., 10:12])
        tau = kp * (q_d - obs[..., 0:2]) + kd * (dq_d - obs[..., 2:4])
        return np.clip(tau / self.max_torque, -1.0, 1.0).astype(np.float32)

    # ------------------------------------------------------------------ gym API
    def _apply_randomization(self) -> None:
        m, nom, rng = self.model, self._nominal, self.np_random
        m.body_mass[:] = nom["body_mass"]
        m.body_inertia[:] = nom["body_inertia"]
        m.dof_damping[:] = nom["dof_damping"]
        m.dof_frictionloss[:] = nom["dof_frictionloss"]
        m.actuator_gear[:] = nom["actuator_gear"]
        self._motor_strength = np.ones(2)
        if not self.randomize:
            return
        for body in self._link_ids:
            scale = rng.uniform(*self._mass_range)
            # Scale inertia with mass: the link keeps its shape, only its density changes.
            m.body_mass[body] = nom["body_mass"][body] * scale
            m.body_inertia[body] = nom["body_inertia"][body] * scale
        m.dof_damping[:] = nom["dof_damping"] * rng.uniform(*self._damping_range, size=2)
        m.dof_frictionloss[:] = rng.uniform(*self._friction_range, size=2)
        self._motor_strength = rng.uniform(*self._strength_range, size=2)
        m.actuator_gear[:, 0] = nom["actuator_gear"][:, 0] * self._motor_strength

    def _observe(self) -> np.ndarray:
        q, dq = self.data.qpos.copy(), self.data.qvel.copy()
        if self.randomize:
            q += self.np_random.normal(0.0, self.angle_noise_std, size=2)
            dq += self.np_random.normal(0.0, self.velocity_noise_std, size=2)
        p, v = self.forward_kinematics(q, dq)
        t = float(self.data.time)
        p_d, v_d = self.desired_state(t)
        parts = [q, dq, p, v, p_d, v_d]
        if self.tracking_features:
            phase = 2 * np.pi * t / self.period
            parts += [
                self.position_scale * (p_d - p),
                self.velocity_scale * (v_d - v),
                [np.sin(phase), np.cos(phase)],
            ]
        return np.concatenate(parts).astype(np.float32)

    def state_from_observation(
        self, observation: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """The physics state ``(qpos, qvel, time)`` behind an observation (no sensor noise).

        The joint angles and velocities are read as they are; the path's clock from the
        desired state (``cos phi`` from ``desired_x``, ``sin phi`` from ``desired_vx``),
        within one period: the path is periodic. With :meth:`set_state`, a simulator that
        continues from any stored observation (``SimulatorReplay``).

        Examples:
            >>> env = Leg2REnv()
            >>> obs, _ = env.reset(seed=0)
            >>> for _ in range(300):
            ...     obs, *_ = env.step(env.pd_action(obs))
            >>> qpos, qvel, time = env.state_from_observation(obs)
            >>> round(time, 3), round(env.data.time % env.period, 3)
            (0.1, 0.1)
            >>> env.set_state(qpos, qvel, time=time)
            >>> bool(np.abs(env._get_obs() - obs).max() < 1e-5)
            True
        """
        obs = np.asarray(observation, dtype=np.float64)
        (cx, _), (a, _) = self.centre, self.semi_axes
        omega = 2 * np.pi / self.period
        phase = np.arctan2(obs[10] / (a * omega), (cx - obs[8]) / a) % (2 * np.pi)
        return obs[0:2].copy(), obs[2:4].copy(), float(phase / omega)

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray, *, time: float | None = None) -> None:
        """Set the joints (and the path's clock, s) as MuJoCo envs' ``set_state`` does."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        if time is not None:
            self.data.time = float(time)
        mujoco.mj_forward(self.model, self.data)

    def _get_obs(self) -> np.ndarray:  # the name MuJoCo envs give it
        return self._observe()

    def reward_from_observation(self, observation: np.ndarray) -> np.ndarray:
        """The paper's tracking reward computed from (next) observations.

        Args:
            observation: observations ``[..., 12]``.

        Returns:
            Rewards ``[...]``.

        Examples:
            >>> env = Leg2REnv()
            >>> obs = np.zeros(12, dtype=np.float32)
            >>> float(env.reward_from_observation(obs))  # on the path, at the right speed
            1.0
            >>> obs[4] = 0.01  # 1 cm off
            >>> round(float(env.reward_from_observation(obs)), 3)
            0.494
        """
        return leg2r_reward(
            observation, position_scale=self.position_scale, velocity_scale=self.velocity_scale
        )

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        self._apply_randomization()
        if self.initial_phase == "random":  # DeepMimic's reference state initialisation
            self.data.time = self.dt * int(self.np_random.integers(0, round(self.period / self.dt)))
        self._start_time = float(self.data.time)
        q0, dq0 = self.inverse_kinematics(*self.desired_state(self._start_time))
        noise = self.np_random.uniform(-self.init_noise, self.init_noise, size=4)
        self.data.qpos[:] = q0 + noise[:2]
        self.data.qvel[:] = dq0 + noise[2:]
        mujoco.mj_forward(self.model, self.data)
        return self._observe(), self._info()

    def _info(self) -> dict[str, Any]:
        time = float(self.data.time) - self._start_time  # since the reset
        return {"motor_strength": self._motor_strength.copy(), "time": time}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.clip(checked_action(action, size=2, owner="Leg2REnv.step"), -1.0, 1.0)
        # the actuators' command is a fraction of the motor's peak (gear = torque_limit)
        self.data.ctrl[:] = action * self.max_torque / self.torque_limit
        mujoco.mj_step(self.model, self.data, nstep=self.control_substeps)  # torques held
        obs = self._observe()
        reward = float(self.reward_from_observation(obs))
        info = self._info()
        info["tracking_error"] = float(np.linalg.norm(obs[4:6] - obs[8:10]))
        limit = self.max_tracking_error
        return obs, reward, limit is not None and info["tracking_error"] > limit, False, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            if _glfw_without_display():
                self._renderer = _EGLRenderer(self.model, self.height, self.width)
            else:
                self._renderer = mujoco.Renderer(self.model, self.height, self.width)
        p_d, _ = self.desired_state(float(self.data.time))
        self.data.mocap_pos[self._target_mocap] = [p_d[0], 0.0, p_d[1]]
        mujoco.mj_forward(self.model, self.data)
        if isinstance(self._renderer, _EGLRenderer):
            return self._renderer.render(self.model, self.data)
        self._renderer.update_scene(self.data, camera="side")
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
