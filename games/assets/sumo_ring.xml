<!-- dmat-games: the sumo arena. A floor and the drawn ring (visual only:
     the ring radius is drawn per episode and enforced by the rules, so the
     disc shows the largest radius and the rules use the episode's). -->
<mujoco model="sumo_ring">
  <worldbody>
    <light name="top" pos="0 0 6" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" size="8 8 0.1" contype="4" conaffinity="3" rgba="0.75 0.75 0.7 1"/>
    <geom name="ring" type="cylinder" pos="0 0 0.001" size="4.5 0.001" contype="0" conaffinity="0" rgba="0.85 0.8 0.6 1"/>
  </worldbody>
</mujoco>
