<!-- dmat-games: the Kick and Defend field. A floor, the goal line at x = +4,
     two posts at y = +-3 on it (solid) and a crossbar (visual only). -->
<mujoco model="football">
  <worldbody>
    <light name="top" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="8 8 0.1" contype="4" conaffinity="3" rgba="0.6 0.75 0.6 1"/>
    <geom name="goal_line" type="box" pos="4 0 0.001" size="0.02 8 0.001" contype="0" conaffinity="0" rgba="1 1 1 1"/>
    <geom name="post_left" type="cylinder" pos="4 3 1" size="0.06 1" contype="4" conaffinity="3" rgba="1 1 1 1"/>
    <geom name="post_right" type="cylinder" pos="4 -3 1" size="0.06 1" contype="4" conaffinity="3" rgba="1 1 1 1"/>
    <geom name="crossbar" type="capsule" fromto="4 -3 2 4 3 2" size="0.05" contype="0" conaffinity="0" rgba="1 1 1 1"/>
  </worldbody>
</mujoco>
