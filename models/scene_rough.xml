<!-- The XGO Rider on rough ground: a height field whose bumps (up to 8 mm) are drawn from the
     scene's seed when the virtual Rider loads it (xgo_gym.sim.model). -->
<mujoco model="xgo_rider_rough">
  <compiler angle="radian" autolimits="true"/>
  <!-- island off: one robot is one island, so looking for islands only costs time;
       the height field keeps its midphase. The results are the same. -->
  <option timestep="0.002" integrator="implicitfast">
    <flag island="disable"/>
  </option>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <asset>
    <hfield name="terrain" nrow="161" ncol="161" size="4 4 0.008 0.01"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.5 0.45" rgb2="0.45 0.4 0.35"
             width="256" height="256"/>
    <material name="terrain" texture="grid" texrepeat="16 16"/>
  </asset>
  <include file="rider.xml"/>
  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true" castshadow="false"/>
    <geom name="floor" type="hfield" hfield="terrain" material="terrain" friction="1.0 0.005 0.0001"/>
    <camera name="follow" mode="trackcom" pos="0.6 -0.6 0.35" xyaxes="0.707 0.707 0 -0.25 0.25 0.93"/>
  </worldbody>
</mujoco>
