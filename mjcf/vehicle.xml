<!-- The ego car: about 4.5 x 1.9 m, 1500 kg, front-wheel steering, rear-wheel drive.
     Included by the world model. Frame: body "ego" origin at the centre of the footprint
     at ground level, x forward, y left, z up.

     Dynamics choices (the "why"):
     - Wheels collide as spheres: one smooth contact point each, rotation-invariant, so
       fast wheel spin costs no accuracy and there is no cylinder-edge chatter. The
       cylinders you see are drawn only (contype = conaffinity = 0).
     - Each wheel hangs on a vertical slide joint with a spring-damper (the suspension),
       so kerbs and contact stiffness do not shake the chassis.
     - Steering is a position servo on each front knuckle; mjdrive computes Ackermann
       angles from the steer command. Drive and brake torques are computed each physics
       step in Rust (engine curve, brake saturation) and applied through the wheel motors,
       which keeps the control model explicit and testable.
     - The visible geoms are in group 4, which the cameras never draw: the car must not
       see itself (the side cameras would show its bodywork, a cue the centre camera
       never has at test time). Groups do not affect collisions.
     - Tyre friction 1.0 sliding, with small torsional/rolling terms (condim 3 keeps it
       cheap); chassis contacts are softer than the MuJoCo default. -->
<mujoco>
  <default>
    <default class="ego_wheel_col">
      <geom type="sphere" size="0.34" condim="3" friction="1.0 0.005 0.0001" contype="1" conaffinity="0" group="3" mass="25" solref="0.02 1"/>
    </default>
    <default class="ego_wheel_vis">
      <geom type="cylinder" size="0.34 0.11" euler="1.5708 0 0" contype="0" conaffinity="0" mass="0" material="ego_tyre" group="4"/>
    </default>
    <default class="ego_susp">
      <joint type="slide" axis="0 0 1" range="-0.12 0.12" stiffness="60000" damping="5000" armature="1"/>
    </default>
    <default class="ego_spin">
      <joint type="hinge" axis="0 1 0" damping="0.5" armature="0.5"/>
    </default>
    <default class="ego_steer">
      <joint type="hinge" axis="0 0 1" range="-0.65 0.65" damping="60" armature="1"/>
    </default>
  </default>

  <asset>
    <material name="ego_paint" rgba="0.12 0.28 0.62 1" specular="0.6" shininess="0.6"/>
    <material name="ego_glass" rgba="0.08 0.1 0.12 1" specular="0.9" shininess="0.9"/>
    <material name="ego_tyre" rgba="0.05 0.05 0.05 1"/>
  </asset>

  <worldbody>
    <body name="ego" pos="0 0 0">
      <freejoint name="ego_root"/>
      <!-- Chassis mass 1300 kg low in the body plus the cabin: CoM about 0.55 m high. -->
      <geom name="ego_chassis" type="box" pos="0 0 0.62" size="2.25 0.95 0.3" mass="1300" material="ego_paint" contype="3" conaffinity="2" solref="0.03 1" group="4"/>
      <geom name="ego_cabin" type="box" pos="-0.25 0 1.2" size="1.2 0.85 0.3" mass="100" material="ego_glass" contype="3" conaffinity="2" solref="0.03 1" group="4"/>
      <!-- mjdrive inserts the cameras here -->
      <!-- @CAMERAS@ -->
      <body name="ego_susp_fl" pos="1.4 0.8 0.28">
        <joint name="ego_susp_fl" class="ego_susp"/>
        <inertial pos="0 0 0" mass="10" diaginertia="0.2 0.2 0.2"/>
        <body name="ego_knuckle_fl">
          <joint name="ego_steer_fl" class="ego_steer"/>
          <inertial pos="0 0 0" mass="5" diaginertia="0.1 0.1 0.1"/>
          <body name="ego_wheel_fl">
            <joint name="ego_spin_fl" class="ego_spin"/>
            <geom name="ego_wheel_fl" class="ego_wheel_col"/>
            <geom class="ego_wheel_vis"/>
          </body>
        </body>
      </body>
      <body name="ego_susp_fr" pos="1.4 -0.8 0.28">
        <joint name="ego_susp_fr" class="ego_susp"/>
        <inertial pos="0 0 0" mass="10" diaginertia="0.2 0.2 0.2"/>
        <body name="ego_knuckle_fr">
          <joint name="ego_steer_fr" class="ego_steer"/>
          <inertial pos="0 0 0" mass="5" diaginertia="0.1 0.1 0.1"/>
          <body name="ego_wheel_fr">
            <joint name="ego_spin_fr" class="ego_spin"/>
            <geom name="ego_wheel_fr" class="ego_wheel_col"/>
            <geom class="ego_wheel_vis"/>
          </body>
        </body>
      </body>
      <body name="ego_susp_rl" pos="-1.4 0.8 0.28">
        <joint name="ego_susp_rl" class="ego_susp"/>
        <inertial pos="0 0 0" mass="15" diaginertia="0.2 0.2 0.2"/>
        <body name="ego_wheel_rl">
          <joint name="ego_spin_rl" class="ego_spin"/>
          <geom name="ego_wheel_rl" class="ego_wheel_col"/>
          <geom class="ego_wheel_vis"/>
        </body>
      </body>
      <body name="ego_susp_rr" pos="-1.4 -0.8 0.28">
        <joint name="ego_susp_rr" class="ego_susp"/>
        <inertial pos="0 0 0" mass="15" diaginertia="0.2 0.2 0.2"/>
        <body name="ego_wheel_rr">
          <joint name="ego_spin_rr" class="ego_spin"/>
          <geom name="ego_wheel_rr" class="ego_wheel_col"/>
          <geom class="ego_wheel_vis"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <position name="ego_steer_fl" joint="ego_steer_fl" kp="4000" ctrlrange="-0.65 0.65"/>
    <position name="ego_steer_fr" joint="ego_steer_fr" kp="4000" ctrlrange="-0.65 0.65"/>
    <motor name="ego_torque_fl" joint="ego_spin_fl" gear="1" ctrlrange="-3000 3000"/>
    <motor name="ego_torque_fr" joint="ego_spin_fr" gear="1" ctrlrange="-3000 3000"/>
    <motor name="ego_torque_rl" joint="ego_spin_rl" gear="1" ctrlrange="-3000 3000"/>
    <motor name="ego_torque_rr" joint="ego_spin_rr" gear="1" ctrlrange="-3000 3000"/>
  </actuator>
</mujoco>
