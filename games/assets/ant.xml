<!-- dmat-games: the ant body, written for this project.
     A sphere torso and four two-segment legs (hip hinge about z, ankle hinge
     about the horizontal axis across the leg): 9 bodies, 8 hinges + 1 free
     joint (qpos 15, qvel 14), 8 motors with controls in [-1, 1].
     Placeholders filled when a game is composed (model.rs):
       {agent}        name prefix and default class (agent0 / agent1)
       {pos} {quat}   the torso's initial placement
       {contype} {conaffinity} {rgba}  per-agent collision bits and colour
     The agent's geoms collide with the other agent, the floor and the ball,
     never with each other (see model.rs). -->
<mujoco model="ant">
  <default>
    <default class="{agent}">
      <joint type="hinge" limited="true" damping="1" armature="0.5"/>
      <geom type="capsule" density="8" friction="1 0.5 0.5" condim="3"
            contype="{contype}" conaffinity="{conaffinity}" rgba="{rgba}"/>
      <motor ctrllimited="true" ctrlrange="-1 1" gear="80"/>
    </default>
  </default>
  <worldbody>
    <body name="{agent}/torso" pos="{pos}" quat="{quat}" childclass="{agent}">
      <freejoint name="{agent}/root"/>
      <geom name="{agent}/torso" type="sphere" size="0.26"/>
      <body name="{agent}/fl_upper" pos="0 0 0">
        <joint name="{agent}/fl_hip" axis="0 0 1" range="-35 35"/>
        <geom name="{agent}/fl_upper" fromto="0 0 0 0.3 0.3 0" size="0.075"/>
        <body name="{agent}/fl_lower" pos="0.3 0.3 0">
          <joint name="{agent}/fl_ankle" axis="-1 1 0" range="-30 30"/>
          <geom name="{agent}/fl_lower" fromto="0 0 0 0.25 0.25 -0.48" size="0.07"/>
        </body>
      </body>
      <body name="{agent}/fr_upper" pos="0 0 0">
        <joint name="{agent}/fr_hip" axis="0 0 1" range="-35 35"/>
        <geom name="{agent}/fr_upper" fromto="0 0 0 0.3 -0.3 0" size="0.075"/>
        <body name="{agent}/fr_lower" pos="0.3 -0.3 0">
          <joint name="{agent}/fr_ankle" axis="1 1 0" range="-30 30"/>
          <geom name="{agent}/fr_lower" fromto="0 0 0 0.25 -0.25 -0.48" size="0.07"/>
        </body>
      </body>
      <body name="{agent}/bl_upper" pos="0 0 0">
        <joint name="{agent}/bl_hip" axis="0 0 1" range="-35 35"/>
        <geom name="{agent}/bl_upper" fromto="0 0 0 -0.3 0.3 0" size="0.075"/>
        <body name="{agent}/bl_lower" pos="-0.3 0.3 0">
          <joint name="{agent}/bl_ankle" axis="-1 -1 0" range="-30 30"/>
          <geom name="{agent}/bl_lower" fromto="0 0 0 -0.25 0.25 -0.48" size="0.07"/>
        </body>
      </body>
      <body name="{agent}/br_upper" pos="0 0 0">
        <joint name="{agent}/br_hip" axis="0 0 1" range="-35 35"/>
        <geom name="{agent}/br_upper" fromto="0 0 0 -0.3 -0.3 0" size="0.075"/>
        <body name="{agent}/br_lower" pos="-0.3 -0.3 0">
          <joint name="{agent}/br_ankle" axis="1 -1 0" range="-30 30"/>
          <geom name="{agent}/br_lower" fromto="0 0 0 -0.25 -0.25 -0.48" size="0.07"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="{agent}/fl_hip" joint="{agent}/fl_hip" class="{agent}"/>
    <motor name="{agent}/fl_ankle" joint="{agent}/fl_ankle" class="{agent}"/>
    <motor name="{agent}/fr_hip" joint="{agent}/fr_hip" class="{agent}"/>
    <motor name="{agent}/fr_ankle" joint="{agent}/fr_ankle" class="{agent}"/>
    <motor name="{agent}/bl_hip" joint="{agent}/bl_hip" class="{agent}"/>
    <motor name="{agent}/bl_ankle" joint="{agent}/bl_ankle" class="{agent}"/>
    <motor name="{agent}/br_hip" joint="{agent}/br_hip" class="{agent}"/>
    <motor name="{agent}/br_ankle" joint="{agent}/br_ankle" class="{agent}"/>
  </actuator>
</mujoco>
