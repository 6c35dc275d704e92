<!--
  XGO Rider (stock R-1.1.6 robot), simplified. Every number and its source: models/README.md.
  Frames: x forward, y left, z up. The chassis carries the IMU; each leg is one vertical slide
  (the real linkage, reduced to the extension it produces) ending in a wheel hub.
  Included by the scene files; not loadable on its own.
-->
<mujoco>
  <default>
    <default class="rider">
      <joint damping="0" armature="0"/>
      <geom contype="0" conaffinity="0" group="1" density="0"/>
      <default class="wheel_contact">
        <geom type="sphere" size="0.0308" contype="1" conaffinity="1" condim="3" group="3"
              friction="1.0 0.005 0.0001" solref="0.004 1" rgba="0.1 0.1 0.1 0"/>
      </default>
      <default class="tyre">
        <geom type="cylinder" size="0.0308 0.00785" rgba="0.12 0.12 0.12 1"/>
      </default>
      <default class="led">
        <geom type="sphere" size="0.004" rgba="0.05 0.05 0.05 1"/>
      </default>
      <!-- Hub motor: a torque source behind the servo's integer speed field (+-1023 units),
           kt N m per unit, with its dead time and first-order lag (the drive model). -->
      <default class="hub_motor">
        <general gainprm="1.84e-4" dyntype="filter" dynprm="0.0072" delay="0.002" nsample="8"
                 actearly="true" ctrlrange="-1023 1023" ctrllimited="true"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="chassis" pos="0 0 0.1255" childclass="rider">
      <freejoint name="root"/>
      <!-- 260.8 g: the base (198.0 g: shell, ESP32 board, 68.9 g battery, leg servos) and the
           CM5 assembly (62.8 g), as one rigid body. The centre of mass is not measured: it is
           put where the whole robot's is over the axle. -->
      <inertial pos="0.0039 0 -0.00614" mass="0.26082"
                fullinertia="1.634e-4 1.653e-4 2.234e-4 -8.6e-8 2.148e-5 2.2e-7"/>
      <geom name="chassis" type="box" size="0.045 0.036 0.025" contype="1" conaffinity="1" group="0"
            rgba="0.85 0.85 0.88 1"/>
      <geom name="screen" type="box" size="0.002 0.024 0.018" pos="0.045 0 0.002" rgba="0.05 0.05 0.1 1"/>
      <geom name="led_1" class="led" pos="0.040 0.031 0.026"/>
      <geom name="led_2" class="led" pos="-0.040 0.031 0.026"/>
      <geom name="led_3" class="led" pos="-0.040 -0.031 0.026"/>
      <geom name="led_4" class="led" pos="0.040 -0.031 0.026"/>
      <site name="imu" pos="0 0 -0.005" size="0.005"/>

      <body name="left_leg" pos="0 0.0433 0">
        <joint name="left_leg" type="slide" axis="0 0 -1" range="0 0.036" limited="true" damping="1"/>
        <!-- Leg linkage and hub-motor stator, 98.9 g. -->
        <inertial pos="-0.0051 -0.0027 -0.0581" mass="0.0989"
                  fullinertia="3.403e-5 6.025e-5 3.943e-5 -3.78e-6 1.026e-5 2.81e-6"/>
        <geom name="left_leg" type="capsule" fromto="0 0 0 0 0 -0.063" size="0.004" rgba="0.15 0.15 0.15 1"/>
        <body name="left_wheel" pos="0 0 -0.063">
          <!-- Rotor and tyre, 59.8 g; viscous drag and Coulomb friction of the hub. -->
          <joint name="left_wheel" type="hinge" axis="0 1 0" damping="2e-3" frictionloss="0"/>
          <inertial pos="0 0 0" mass="0.0598" diaginertia="1.825e-5 2.915e-5 1.825e-5"/>
          <geom name="left_wheel" class="wheel_contact"/>
          <geom name="left_tyre" class="tyre" quat="0.70710678 0.70710678 0 0"/>
        </body>
      </body>

      <body name="right_leg" pos="0 -0.0433 0">
        <joint name="right_leg" type="slide" axis="0 0 -1" range="0 0.036" limited="true" damping="1"/>
        <inertial pos="-0.0051 0.0027 -0.0581" mass="0.0989"
                  fullinertia="3.403e-5 6.025e-5 3.943e-5 3.78e-6 1.026e-5 -2.81e-6"/>
        <geom name="right_leg" type="capsule" fromto="0 0 0 0 0 -0.063" size="0.004" rgba="0.15 0.15 0.15 1"/>
        <body name="right_wheel" pos="0 0 -0.063">
          <joint name="right_wheel" type="hinge" axis="0 1 0" damping="2e-3" frictionloss="0"/>
          <inertial pos="0 0 0" mass="0.0598" diaginertia="1.825e-5 2.915e-5 1.825e-5"/>
          <geom name="right_wheel" class="wheel_contact"/>
          <geom name="right_tyre" class="tyre" quat="0.70710678 0.70710678 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Leg servos through the linkage, as a stiffness on the extension, with a 20 ms lag. The
         command delay and slew are the firmware emulation's. -->
    <position name="left_leg" joint="left_leg" kp="1200" kv="25" timeconst="0.02" ctrlrange="0 0.036"
              forcerange="-15 15" forcelimited="true"/>
    <position name="right_leg" joint="right_leg" kp="1200" kv="25" timeconst="0.02" ctrlrange="0 0.036"
              forcerange="-15 15" forcelimited="true"/>
    <general name="left_wheel" class="hub_motor" joint="left_wheel"/>
    <general name="right_wheel" class="hub_motor" joint="right_wheel"/>
  </actuator>

  <sensor>
    <!-- The IMU reports 2.5 ms late (interpolated between the 2 ms steps). -->
    <gyro name="gyro" site="imu" delay="0.0025" nsample="8" interp="linear"/>
    <accelerometer name="accelerometer" site="imu" delay="0.0025" nsample="8" interp="linear"/>
    <framequat name="orientation" objtype="site" objname="imu" delay="0.0025" nsample="8" interp="linear"/>
    <!-- Hub motor encoders and leg servo positions, in this order (read as one block). -->
    <jointpos name="left_wheel_angle" joint="left_wheel"/>
    <jointpos name="right_wheel_angle" joint="right_wheel"/>
    <jointvel name="left_wheel_speed" joint="left_wheel"/>
    <jointvel name="right_wheel_speed" joint="right_wheel"/>
    <jointpos name="left_leg_extension" joint="left_leg"/>
    <jointpos name="right_leg_extension" joint="right_leg"/>
  </sensor>
</mujoco>
