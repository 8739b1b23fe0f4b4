<?xml version="1.0"?>
<!-- grasplog packaged copy of the Techman TM5-700 nominal URDF.
     Source: TechmanRobotInc/tmr_ros1 @ 3075175aff9e70f0a4fd24ee0ec1a6be883568b1, tm_description/urdf/tm5-700-nominal.urdf
     (xacro-generated). BSD-3-Clause, Copyright (c) 2019-2024, TECHMAN ROBOT INC., see LICENSE_BSD-3-Clause.txt.
     Edits listed in PROVENANCE.md: gazebo, transmission tags and OBJ visuals removed (visuals now show the collision
     STLs), root link world -> base_link, frame gripper added, mesh paths relative (meshes/...). Joint origins, axes and
     limits are unchanged. -->
<robot name="tm5-700">
  <material name="grey">
    <color rgba="0.75 0.75 0.75 1.0" />
  </material>
  <link name="link_0">
    <visual>
      <geometry>
        <mesh filename="meshes/tm5-900/collision/tm5-base_c.stl" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <geometry>
        <mesh filename="meshes/tm5-900/collision/tm5-base_c.stl" />
      </geometry>
    </collision>
    <inertial>
      <mass value="1.0" />
      <origin rpy="0.000000 0.000000 0.000000" xyz="0.000000 0.000000 0.000000" />
      <inertia ixx="0.00110833289" ixy="0.0" ixz="0.0" iyy="0.00110833289" iyz="0.0" izz="0.0018" />
    </inertial>
  </link>
  <joint name="shoulder_1_joint" type="revolute">
    <parent link="link_0" />
    <child link="link_1" />
    <origin rpy="0.000000 -0.000000 0.000000" xyz="0.000000 0.000000 0.145200" />
    <axis xyz="0 0 1" />
    <limit effort="157" lower="-4.71238898038469" upper="4.71238898038469" velocity="3.141592653589793" />
    <dynamics damping="0.0" friction="0.0" />
  </joint>
  <link name="link_1">
    <visual>
      <geometry>
        <mesh filename="meshes/tm5-900/collision/tmr_400w_01_c.stl" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <geometry>
        <mesh filename="meshes/tm5-900/collision/tmr_400w_01_c.stl" />
      </geometry>
    </collision>
    <inertial>
      <origin rpy="0.000000 0.000000 0.000000" xyz="0.000000 0.000000 0.000000" />
      <mass value="4.032" />
      <inertia ixx="0.008800119" ixy="0.000000" ixz="0.000000" iyy="0.011548982" iyz="0.000000" izz="0.011970080999999999" />
    </inertial>
  </link>
  <joint name="shoulder_2_joint" type="revolute">
    <parent link="link_1" />
    <child link="link_2" />
    <origin rpy="-1.570796 -1.570796 0.000000" xyz="0.000000 0.000000 0.000000" />
    <axis xyz="0 0 1" />
    <limit effort="157" lower="-3.141592653589793" upper="3.141592653589793" velocity="3.141592653589793" />
    <dynamics damping="0.0" friction="0.0" />
  </joint>
  <link name="link_2">
    <visual>
      <geometry>
        <mesh filename="meshes/tm5-700/collision/tm5-700_arm1_c.stl" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <geometry>
        <mesh filename="meshes/tm5-700/collision/tm5-700_arm1_c.stl" />
      </geometry>
    </collision>
    <inertial>
      <origin rpy="0.000000 0.000000 0.000000" xyz="0.000000 0.000000 0.000000" />
      <mass value="8.567" />
      <inertia ixx="0.023552072" ixy="0.000000" ixz="0.000000" iyy="0.19825197" iyz="0.000000" izz="0.20459254" />
    </inertial>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="link_2" />
    <child link="link_3" />
    <origin rpy="0.000000 -0.000000 0.000000" xyz="0.329000 0.000000 0.000000" />
    <axis xyz="0 0 1" />
    <limit effort="157" lower="-2.705260340591211" upper="2.705260340591211" velocity="3.141592653589793" />
    <dynamics damping="0.0" friction="0.0" />
  </joint>
  <link name="link_3">
    <visual>
      <geometry>
        <mesh filename="meshes/tm5-700/collision/tm5-700_arm2_c.stl" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <geometry>
        <mesh filename="meshes/tm5-700/collision/tm5-700_arm2_c.stl" />
      </geometry>
    </collision>
    <inertial>
      <origin rpy="0.000000 0.000000 0.000000" xyz="0.000000 0.000000 0.000000" />
      <mass value="2.273" />
      <inertia ixx="0.003380181" ixy="0.000000" ixz="0.000000" iyy="0.033829144" iyz="0.000000" izz="0.034328203" />
    </inertial>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="link_3" />
    <child link="link_4" />
    <origin rpy="0.000000 -0.000000 1.570796" xyz="0.311500 0.000000 -0.122300" />
    <axis xyz="0 0 1" />
    <limit effort="43" lower="-3.141592653589793" upper="3.141592653589793" velocity="3.9269908169872414" />
    <dynamics damping="0.0" friction="0.0" />
  </joint>
  <link name="link_4">
    <visual>
      <geometry>
        <mesh filename="meshes/tm5-900/collision/tmr_100w_01_c.stl" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <geometry>
        <mesh filename="meshes/tm5-900/collision/tmr_100w_01_c.stl" />
      </geometry>
    </collision>
    <inertial>
      <origin rpy="0.000000 0.000000 0.000000" xyz="0.000000 0.000000 0.000000" />
      <mass value="1.576" />
      <inertia ixx="0.002058405" ixy="0.000000" ixz="0.000000" iyy="0.0025630790000000002" iyz="0.000000" izz="0.00264321" />
    </inertial>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="link_4" />
    <child link="link_5" />
    <origin rpy="1.570796 -0.000000 0.000000" xyz="0.000000 -0.106000 0.000000" />
    <axis xyz="0 0 1" />
    <limit effort="43" lower="-3.141592653589793" upper="3.141592653589793" velocity="3.9269908169872414" />
    <dynamics damping="0.0" friction="0.0" />
  </joint>
  <link name="link_5">
    <visual>
      <geometry>
        <mesh filename="meshes/tm5-900/collision/tmr_100w_02_c.stl" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <geometry>
        <mesh filename="meshes/tm5-900/collision/tmr_100w_02_c.stl" />
      </geometry>
    </collision>
    <inertial>
      <origin rpy="0.000000 0.000000 0.000000" xyz="0.000000 0.000000 0.000000" />
      <mass value="1.576" />
      <inertia ixx="0.002058405" ixy="0.000000" ixz="0.000000" iyy="0.0025630790000000002" iyz="0.000000" izz="0.00264321" />
    </inertial>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="link_5" />
    <child link="link_6" />
    <origin rpy="1.570796 -0.000000 0.000000" xyz="0.000000 -0.113150 0.000000" />
    <axis xyz="0 0 1" />
    <limit effort="43" lower="-4.71238898038469" upper="4.71238898038469" velocity="3.9269908169872414" />
    <dynamics damping="0.0" friction="0.0" />
  </joint>
  <link name="link_6">
    <visual>
      <geometry>
        <mesh filename="meshes/tm5-900/collision/tmr_ee_c.stl" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <geometry>
        <mesh filename="meshes/tm5-900/collision/tmr_ee_c.stl" />
      </geometry>
    </collision>
    <inertial>
      <origin rpy="0.000000 0.000000 0.000000" xyz="0.000000 0.000000 0.000000" />
      <mass value="0.65" />
      <inertia ixx="0.000774544" ixy="0.000000" ixz="0.000000" iyy="0.001383811" iyz="0.000000" izz="0.001559496" />
    </inertial>
  </link>
  <joint name="flange_fixed_joint" type="fixed">
    <parent link="link_6" />
    <child link="flange_link" />
    <origin rpy="0.000000 0.000000 0.000000" xyz="0.000000 0.000000 0.000000" />
  </joint>
  <link name="flange_link" />
  <link name="base" />
  <joint name="base_fixed_joint" type="fixed">
    <parent link="base" />
    <child link="link_0" />
    <origin rpy="0.000000 0.000000 0.000000" xyz="0.000000 0.000000 0.000000" />
  </joint>
  <link name="tool0" />
  <joint name="flange_link-tool0" type="fixed">
    <parent link="flange_link" />
    <child link="tool0" />
    <origin rpy="0.000000 0.000000 0.000000" xyz="0.000000 0.000000 0.000000" />
  </joint>
  <link name="base_link" />
  <joint name="base_link-base" type="fixed">
    <parent link="base_link" />
    <child link="base" />
    <origin rpy="0 0 0" xyz="0 0 0" />
  </joint>
  <!-- grasplog: gripper = point between the fingertips of seed 000's 3-D printed parallel gripper, assumed 0.150 m from the flange along tool0 +z; +z approach, +x closing axis (tool0 +x) -->
  <joint name="tool0-gripper" type="fixed">
    <parent link="tool0" />
    <child link="gripper" />
    <origin xyz="0 0 0.15" rpy="0 0 0" />
  </joint>
  <link name="gripper" />
</robot>
