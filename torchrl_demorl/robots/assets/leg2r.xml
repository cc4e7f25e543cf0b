<!--
  Planar two-link (2R) quadruped leg on a test bench: the hip is fixed in the
  world and the leg hangs in the air (as in the hardware-in-loop set-up of
  Mishra et al., ICRA 2022). Sizes follow a small Stoch-like leg.

  Frame: x forward, z up, the leg moves in the x-z plane. Both hinges turn
  about -y so that a positive angle swings the part below forward (+x).
  hip  = thigh angle from the downward vertical,
  knee = shank angle relative to the thigh (<= 0: the knee points forward).

  thigh 0.15 m, 0.20 kg; shank 0.15 m, 0.10 kg (knee motor sits at the hip);
  motors: 3 N m peak, rotor+gearbox inertia (armature) 5e-4 kg m^2,
  viscous damping 0.01 N m s/rad, dry friction 0.005 N m.
  The actuators take a normalised command in [-1, 1]; gear = torque limit.
-->
<mujoco model="leg2r">
  <compiler angle="radian" autolimits="true"/>
  <!-- 500 Hz torque control, as on the hardware; implicitfast integrates joint damping stably. -->
  <option timestep="0.002" gravity="0 0 -9.81" integrator="implicitfast"/>

  <visual>
    <global offwidth="640" offheight="640"/>
  </visual>

  <default>
    <joint type="hinge" axis="0 -1 0" damping="0.01" armature="0.0005" frictionloss="0.005"/>
    <!-- Links do not collide with anything: the leg swings in free air. -->
    <geom type="capsule" contype="0" conaffinity="0"/>
    <motor ctrlrange="-1 1" gear="3"/>
  </default>

  <worldbody>
    <light name="top" pos="0 -0.5 0.5" dir="0 1 -1"/>
    <camera name="side" pos="0 -0.75 -0.15" xyaxes="1 0 0 0 0 1"/>
    <!-- Test-bench mount (visual only). -->
    <geom name="mount" type="box" pos="0 0.04 0.03" size="0.06 0.01 0.05" rgba="0.4 0.4 0.4 1"/>
    <body name="thigh" pos="0 0 0">
      <joint name="hip" range="-1.5708 1.5708"/>
      <geom name="thigh" fromto="0 0 0 0 0 -0.15" size="0.012" mass="0.20" rgba="0.2 0.4 0.8 1"/>
      <body name="shank" pos="0 0 -0.15">
        <joint name="knee" range="-2.6 0"/>
        <geom name="shank" fromto="0 0 0 0 0 -0.15" size="0.008" mass="0.10" rgba="0.8 0.4 0.2 1"/>
        <site name="foot" pos="0 0 -0.15" size="0.012" rgba="0.1 0.1 0.1 1"/>
      </body>
    </body>
    <!-- Marker for the desired foot position (moved by the env each step; visual only). -->
    <body name="target" mocap="true" pos="0 0 -0.22">
      <geom name="target" type="sphere" size="0.008" rgba="0.1 0.8 0.1 0.6" contype="0" conaffinity="0"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="hip" joint="hip"/>
    <motor name="knee" joint="knee"/>
  </actuator>
</mujoco>
