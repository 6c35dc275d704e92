<!-- The XGO Rider on a 5 degree ramp rising along +x, with flat ground behind it. -->
<mujoco model="xgo_rider_slope">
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
    <geom name="floor" type="plane" size="10 10 0.1" material="floor" friction="1.0 0.005 0.0001"/>
    <!-- A plane tilted by 5 deg about y, hinged at x = 0.3 m. -->
    <geom name="ramp" type="box" size="2 2 0.01" pos="2.2924 0 0.1644" euler="0 -0.0872665 0"
          material="floor" friction="1.0 0.005 0.0001"/>
    <camera name="follow" mode="trackcom" pos="0.6 -0.6 0.35" xyaxes="0.707 0.707 0 -0.25 0.25 0.93"/>
  </worldbody>
</mujoco>
