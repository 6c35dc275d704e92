<!--
  XGO Rider, simplified. Every number and its source: models/README.md.
  Frames: x forward, y left, z up. The chassis carries the IMU; each leg is one vertical slide
  (the real carbon-fibre linkage, reduced to the extension it produces) ending in a wheel hub.
  Included by the scene files; not loadable on its own.
-->
<mujoco>
  <default>
    <default class="rider">
      <joint damping="0" armature="0"/>
      <geom contype="0" conaffinity="0" group="1" density="0"/>
      <default class="wheel_contact">
        <geom type="sphere" size="0.0275" contype="1" conaffinity="1" condim="3" group="3"
              friction="1.0 0.005 0.0001" solref="0.004 1" rgba="0.1 0.1 0.1 0"/>
      </default>
      <default class="tyre">
        <geom type="cylinder" size="0.0275 0.010" rgba="0.12 0.12 0.12 1"/>
      </default>
      <default class="led">
        <geom type="sphere" size="0.004" rgba="0.05 0.05 0.05 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <body name="chassis" pos="0 0 0.112" childclass="rider">
      <freejoint name="root"/>
      <!-- 330 g: shell, CM4 board and screen, ESP32 board, 2S 18500 pack, two leg servos. -->
      <geom name="chassis" type="box" size="0.050 0.035 0.0225" mass="0.330" density="1"
            contype="1" conaffinity="1" group="0" rgba="0.85 0.85 0.88 1"/>
      <geom name="screen" type="box" size="0.002 0.024 0.018" pos="0.050 0 0.002" rgba="0.05 0.05 0.1 1"/>
      <geom name="led_1" class="led" pos="0.045 0.030 0.024"/>
      <geom name="led_2" class="led" pos="-0.045 0.030 0.024"/>
      <geom name="led_3" class="led" pos="-0.045 -0.030 0.024"/>
      <geom name="led_4" class="led" pos="0.045 -0.030 0.024"/>
      <site name="imu" pos="0 0 0" size="0.005"/>

      <body name="left_leg" pos="0 0.049 0">
        <joint name="left_leg" type="slide" axis="0 0 -1" range="0 0.042" limited="true"/>
        <inertial pos="0 0 -0.032" mass="0.025" diaginertia="1.2e-5 1.2e-5 1.0e-6"/>
        <geom name="left_leg" type="capsule" fromto="0 0 0 0 0 -0.0635" size="0.005" rgba="0.15 0.15 0.15 1"/>
        <body name="left_wheel" pos="0 0 -0.0635">
          <joint name="left_wheel" type="hinge" axis="0 1 0"/>
          <inertial pos="0 0 0" mass="0.090" diaginertia="2.0e-5 3.4e-5 2.0e-5"/>
          <geom name="left_wheel" class="wheel_contact"/>
          <geom name="left_tyre" class="tyre" quat="0.70710678 0.70710678 0 0"/>
        </body>
      </body>

      <body name="right_leg" pos="0 -0.049 0">
        <joint name="right_leg" type="slide" axis="0 0 -1" range="0 0.042" limited="true"/>
        <inertial pos="0 0 -0.032" mass="0.025" diaginertia="1.2e-5 1.2e-5 1.0e-6"/>
        <geom name="right_leg" type="capsule" fromto="0 0 0 0 0 -0.0635" size="0.005" rgba="0.15 0.15 0.15 1"/>
        <body name="right_wheel" pos="0 0 -0.0635">
          <joint name="right_wheel" type="hinge" axis="0 1 0"/>
          <inertial pos="0 0 0" mass="0.090" diaginertia="2.0e-5 3.4e-5 2.0e-5"/>
          <geom name="right_wheel" class="wheel_contact"/>
          <geom name="right_tyre" class="tyre" quat="0.70710678 0.70710678 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <!-- Leg servos: 4.5 kg.cm bus servos through a ~40 mm lever: kp 5.6 N.m/rad -> 3500 N/m,
         kd 0.07 N.m.s/rad -> 44 N.s/m, 0.22 N.m usable -> 5.5 N. The command delay is the
         firmware emulation's. -->
    <position name="left_leg" joint="left_leg" kp="3500" kv="44" ctrlrange="0 0.042"
              forcerange="-5.5 5.5" forcelimited="true"/>
    <position name="right_leg" joint="right_leg" kp="3500" kv="44" ctrlrange="0 0.042"
              forcerange="-5.5 5.5" forcelimited="true"/>
    <!-- Hub motors: torque commanded by the firmware, which applies the torque-speed limit. -->
    <motor name="left_wheel" joint="left_wheel" gear="1" ctrlrange="-0.3 0.3" ctrllimited="true"/>
    <motor name="right_wheel" joint="right_wheel" gear="1" ctrlrange="-0.3 0.3" ctrllimited="true"/>
  </actuator>

  <sensor>
    <gyro name="gyro" site="imu"/>
    <accelerometer name="accelerometer" site="imu"/>
    <framequat name="orientation" objtype="site" objname="imu"/>
    <!-- Hub motor encoders and leg servo positions, in this order (read as one block). -->
    <jointpos name="left_wheel_angle" joint="left_wheel"/>
    <jointpos name="right_wheel_angle" joint="right_wheel"/>
    <jointvel name="left_wheel_speed" joint="left_wheel"/>
    <jointvel name="right_wheel_speed" joint="right_wheel"/>
    <jointpos name="left_leg_extension" joint="left_leg"/>
    <jointpos name="right_leg_extension" joint="right_leg"/>
  </sensor>
</mujoco>
