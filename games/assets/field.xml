<!-- dmat-games: the You Shall Not Pass field. A floor and the runner's goal
     line at x = +4 (visual only; the rule reads the runner's torso x). -->
<mujoco model="field">
  <worldbody>
    <light name="top" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="8 8 0.1" contype="4" conaffinity="3" rgba="0.6 0.75 0.6 1"/>
    <geom name="goal_line" type="box" pos="4 0 0.001" size="0.02 8 0.001" contype="0" conaffinity="0" rgba="1 1 1 1"/>
  </worldbody>
</mujoco>
