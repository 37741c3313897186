<!-- dmat-games: the Kick and Defend ball, a free sphere (qpos 7, qvel 6).
     Composed after both agents so that the ball's qpos comes last. -->
<mujoco model="ball">
  <worldbody>
    <body name="ball" pos="{pos}">
      <freejoint name="ball"/>
      <geom name="ball" type="sphere" size="0.15" mass="0.8" friction="0.8 0.02 0.02" condim="6"
            contype="8" conaffinity="7" rgba="0.95 0.95 0.95 1"/>
    </body>
  </worldbody>
</mujoco>
