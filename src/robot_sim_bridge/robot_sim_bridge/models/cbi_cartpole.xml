<!-- Cart-pole scene: the CB-i upper body with the PS Move in its left hand, a floor and a
     light.  Nothing collides (the cup geoms collide only with a ball, absent here). -->
<mujoco model="cbi_cartpole">
  <include file="cbi_robot.xml"/>
  <!-- no ball here: skip collision detection altogether -->
  <option>
    <flag contact="disable"/>
  </option>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.55 0.55" rgb2="0.45 0.45 0.45"
             width="256" height="256"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
  </asset>
  <worldbody>
    <light name="key" pos="1.5 -1.0 3.0" dir="-0.4 0.4 -1" castshadow="false" diffuse="0.8 0.8 0.8"/>
    <light name="fill" pos="-1.5 2.0 3.0" dir="0.3 -0.3 -1" castshadow="false" diffuse="0.4 0.4 0.4"/>
    <geom name="floor" type="plane" size="5 5 0.1" material="floor" contype="1" conaffinity="0"/>
  </worldbody>
</mujoco>
