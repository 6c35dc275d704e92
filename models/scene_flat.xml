<!-- The XGO Rider on a flat floor. -->
<mujoco model="xgo_rider_flat">
  <compiler angle="radian" autolimits="true"/>
  <!-- island off: one robot is one island, so looking for islands only costs time;
       midphase off: a few primitive geoms need no bounding-volume tree. The results are the same. -->
  <option timestep="0.002" integrator="implicitfast">
    <flag island="disable" midphase="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.6 0.65" rgb2="0.45 0.5 0.55"
             width="256" height="256" mark="edge" markrgb="0.3 0.3 0.3"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
  </asset>
  <include file="rider.xml"/>
  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true" castshadow="false"/>
    <!-- The floor hangs on a mocap body so that an episode can tilt it (slope randomization). -->
    <body name="ground" mocap="true">
      <geom name="floor" type="plane" size="10 10 0.1" material="floor" friction="1.0 0.005 0.0001"/>
    </body>
    <camera name="follow" mode="trackcom" pos="0.6 -0.6 0.35" xyaxes="0.707 0.707 0 -0.25 0.25 0.93"/>
  </worldbody>
</mujoco>
