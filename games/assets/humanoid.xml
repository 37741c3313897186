<!-- dmat-games: the humanoid body, written for this project.
     Capsule limbs, facing +x, about 1.5 m tall standing with feet at z = 0
     when the torso is at z = 1.30. 13 bodies (torso, lower waist, pelvis,
     2 x thigh/shin/foot, 2 x upper/lower arm), 17 hinges + 1 free joint
     (qpos 24, qvel 23), 17 motors with controls in [-1, 1].
     Placeholders as in ant.xml. -->
<mujoco model="humanoid">
  <default>
    <default class="{agent}">
      <joint type="hinge" limited="true" damping="3" armature="0.03" stiffness="1"/>
      <geom type="capsule" density="1000" friction="1 0.1 0.1" condim="3"
            contype="{contype}" conaffinity="{conaffinity}" rgba="{rgba}"/>
      <motor ctrllimited="true" ctrlrange="-1 1" gear="60"/>
    </default>
  </default>
  <worldbody>
    <body name="{agent}/torso" pos="{pos}" quat="{quat}" childclass="{agent}">
      <freejoint name="{agent}/root"/>
      <geom name="{agent}/chest" fromto="0 -0.09 0.02 0 0.09 0.02" size="0.1"/>
      <geom name="{agent}/head" type="sphere" pos="0 0 0.24" size="0.1"/>
      <body name="{agent}/lwaist" pos="0 0 -0.2">
        <joint name="{agent}/abdomen_z" axis="0 0 1" range="-40 40"/>
        <joint name="{agent}/abdomen_y" axis="0 1 0" range="-70 30"/>
        <geom name="{agent}/lwaist" fromto="0 -0.07 0 0 0.07 0" size="0.07"/>
        <body name="{agent}/pelvis" pos="0 0 -0.18">
          <joint name="{agent}/abdomen_x" axis="1 0 0" range="-30 30"/>
          <geom name="{agent}/pelvis" fromto="0 -0.08 0 0 0.08 0" size="0.09"/>
          <body name="{agent}/thigh_r" pos="0 -0.1 -0.05">
            <joint name="{agent}/hip_x_r" axis="1 0 0" range="-30 10"/>
            <joint name="{agent}/hip_z_r" axis="0 0 1" range="-50 30"/>
            <joint name="{agent}/hip_y_r" axis="0 1 0" range="-100 20"/>
            <geom name="{agent}/thigh_r" fromto="0 0 0 0 0 -0.36" size="0.065"/>
            <body name="{agent}/shin_r" pos="0 0 -0.42">
              <joint name="{agent}/knee_r" axis="0 1 0" range="0 150"/>
              <geom name="{agent}/shin_r" fromto="0 0 0 0 0 -0.34" size="0.05"/>
              <body name="{agent}/foot_r" pos="0 0 -0.4">
                <geom name="{agent}/foot_r" fromto="-0.03 0 0 0.1 0 0" size="0.05"/>
              </body>
            </body>
          </body>
          <body name="{agent}/thigh_l" pos="0 0.1 -0.05">
            <joint name="{agent}/hip_x_l" axis="1 0 0" range="-10 30"/>
            <joint name="{agent}/hip_z_l" axis="0 0 1" range="-30 50"/>
            <joint name="{agent}/hip_y_l" axis="0 1 0" range="-100 20"/>
            <geom name="{agent}/thigh_l" fromto="0 0 0 0 0 -0.36" size="0.065"/>
            <body name="{agent}/shin_l" pos="0 0 -0.42">
              <joint name="{agent}/knee_l" axis="0 1 0" range="0 150"/>
              <geom name="{agent}/shin_l" fromto="0 0 0 0 0 -0.34" size="0.05"/>
              <body name="{agent}/foot_l" pos="0 0 -0.4">
                <geom name="{agent}/foot_l" fromto="-0.03 0 0 0.1 0 0" size="0.05"/>
              </body>
            </body>
          </body>
        </body>
      </body>
      <body name="{agent}/upper_arm_r" pos="0 -0.19 0.04">
        <joint name="{agent}/shoulder_x_r" axis="1 0 0" range="-80 20"/>
        <joint name="{agent}/shoulder_y_r" axis="0 1 0" range="-90 60"/>
        <geom name="{agent}/upper_arm_r" fromto="0 0 0 0 -0.02 -0.26" size="0.045"/>
        <body name="{agent}/lower_arm_r" pos="0 -0.02 -0.29">
          <joint name="{agent}/elbow_r" axis="0 1 0" range="-120 0"/>
          <geom name="{agent}/lower_arm_r" fromto="0 0 0 0 0 -0.22" size="0.035"/>
          <geom name="{agent}/hand_r" type="sphere" pos="0 0 -0.26" size="0.045"/>
        </body>
      </body>
      <body name="{agent}/upper_arm_l" pos="0 0.19 0.04">
        <joint name="{agent}/shoulder_x_l" axis="1 0 0" range="-20 80"/>
        <joint name="{agent}/shoulder_y_l" axis="0 1 0" range="-90 60"/>
        <geom name="{agent}/upper_arm_l" fromto="0 0 0 0 0.02 -0.26" size="0.045"/>
        <body name="{agent}/lower_arm_l" pos="0 0.02 -0.29">
          <joint name="{agent}/elbow_l" axis="0 1 0" range="-120 0"/>
          <geom name="{agent}/lower_arm_l" fromto="0 0 0 0 0 -0.22" size="0.035"/>
          <geom name="{agent}/hand_l" type="sphere" pos="0 0 -0.26" size="0.045"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="{agent}/abdomen_z" joint="{agent}/abdomen_z" class="{agent}" gear="60"/>
    <motor name="{agent}/abdomen_y" joint="{agent}/abdomen_y" class="{agent}" gear="60"/>
    <motor name="{agent}/abdomen_x" joint="{agent}/abdomen_x" class="{agent}" gear="60"/>
    <motor name="{agent}/hip_x_r" joint="{agent}/hip_x_r" class="{agent}" gear="80"/>
    <motor name="{agent}/hip_z_r" joint="{agent}/hip_z_r" class="{agent}" gear="80"/>
    <motor name="{agent}/hip_y_r" joint="{agent}/hip_y_r" class="{agent}" gear="120"/>
    <motor name="{agent}/knee_r" joint="{agent}/knee_r" class="{agent}" gear="100"/>
    <motor name="{agent}/hip_x_l" joint="{agent}/hip_x_l" class="{agent}" gear="80"/>
    <motor name="{agent}/hip_z_l" joint="{agent}/hip_z_l" class="{agent}" gear="80"/>
    <motor name="{agent}/hip_y_l" joint="{agent}/hip_y_l" class="{agent}" gear="120"/>
    <motor name="{agent}/knee_l" joint="{agent}/knee_l" class="{agent}" gear="100"/>
    <motor name="{agent}/shoulder_x_r" joint="{agent}/shoulder_x_r" class="{agent}" gear="30"/>
    <motor name="{agent}/shoulder_y_r" joint="{agent}/shoulder_y_r" class="{agent}" gear="30"/>
    <motor name="{agent}/elbow_r" joint="{agent}/elbow_r" class="{agent}" gear="30"/>
    <motor name="{agent}/shoulder_x_l" joint="{agent}/shoulder_x_l" class="{agent}" gear="30"/>
    <motor name="{agent}/shoulder_y_l" joint="{agent}/shoulder_y_l" class="{agent}" gear="30"/>
    <motor name="{agent}/elbow_l" joint="{agent}/elbow_l" class="{agent}" gear="30"/>
  </actuator>
</mujoco>
