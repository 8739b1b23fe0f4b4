<?xml version="1.0"?>
<!-- grasplog packaged copy of the OpenMANIPULATOR-P (6-DoF, no gripper joints) URDF.
     Source: ROBOTIS-GIT/open_manipulator_p @ 47b99deeb644ef94b8c96a40c63970671e4a85f9, hand-expanded xacro
     (open_manipulator_p_robot.urdf.xacro + materials.xacro + open_manipulator_p.urdf.xacro; gazebo and transmission
     includes dropped). Apache-2.0, see LICENSE_Apache-2.0.txt; edits listed in PROVENANCE.md:
     root link world -> base_link, frames tool0 / gripper / camera_link added, mesh paths made relative
     (meshes/*.stl, simplified copies). Joint origins, axes and limits are unchanged. -->
<robot name="open_manipulator_p">
  <material name="black">
    <color rgba="0.0 0.0 0.0 1.0" />
  </material>
  <material name="blue">
    <color rgba="0.0 0.0 0.8 1.0" />
  </material>
  <material name="green">
    <color rgba="0.0 0.8 0.0 1.0" />
  </material>
  <material name="grey">
    <color rgba="0.5 0.5 0.5 1.0" />
  </material>
  <material name="orange">
    <color rgba="1.000000 0.423529 0.039216 1.0" />
  </material>
  <material name="brown">
    <color rgba="0.870588 0.811765 0.764706 1.0" />
  </material>
  <material name="red">
    <color rgba="0.8 0.0 0.0 1.0" />
  </material>
  <material name="white">
    <color rgba="1.0 1.0 1.0 1.0" />
  </material>
  <link name="link1">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link1.stl" scale="0.001 0.001 0.001" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link1.stl" scale="0.001 0.001 0.001" />
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.00023 0.00000 0.06223" rpy="0 0 0" />
      <mass value="0.85644" />
      <inertia ixx="1.0" ixy="0.0" ixz="0.0" iyy="1.0" iyz="0.0" izz="1.0" />
    </inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="link1" />
    <child link="link2" />
    <origin xyz="0.0 0.0 0.126" rpy="0 0 0" />
    <axis xyz="0 0 1" />
    <limit velocity="6.5" effort="1000" lower="-1.5707963267948966" upper="1.5707963267948966" />
    <dynamics damping="0.7" />
  </joint>
  <link name="link2">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link2.stl" scale="0.001 0.001 0.001" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link2.stl" scale="0.001 0.001 0.001" />
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.00000 0.00080 0.03183" rpy="0 0 0" />
      <mass value="0.94658" />
      <inertia ixx="1.0" ixy="0.0" ixz="0.0" iyy="1.0" iyz="0.0" izz="1.0" />
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link2" />
    <child link="link3" />
    <origin xyz="0.0 0.069 0.033" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit velocity="6.5" effort="1000" lower="-1.5707963267948966" upper="1.5707963267948966" />
    <dynamics damping="0.7" />
  </joint>
  <link name="link3">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link3.stl" scale="0.001 0.001 0.001" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link3.stl" scale="0.001 0.001 0.001" />
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.01768 -0.06881 0.20524" rpy="0 0 0" />
      <mass value="1.30260" />
      <inertia ixx="1.0" ixy="0.0" ixz="0.0" iyy="1.0" iyz="0.0" izz="1.0" />
    </inertial>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link3" />
    <child link="link4" />
    <origin xyz="0.03000 -0.01150 0.26400" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit velocity="6.5" effort="1000" lower="-1.5707963267948966" upper="1.5707963267948966" />
    <dynamics damping="0.7" />
  </joint>
  <link name="link4">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link4.stl" scale="0.001 0.001 0.001" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link4.stl" scale="0.001 0.001 0.001" />
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.12475 -0.05716 0.02979" rpy="0 0 0" />
      <mass value="1.15977" />
      <inertia ixx="1.0" ixy="0.0" ixz="0.0" iyy="1.0" iyz="0.0" izz="1.0" />
    </inertial>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link4" />
    <child link="link5" />
    <origin xyz="0.19500 -0.05750 0.03000" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit velocity="6.5" effort="1000" lower="-1.5707963267948966" upper="1.5707963267948966" />
    <dynamics damping="0.7" />
  </joint>
  <link name="link5">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link5.stl" scale="0.001 0.001 0.001" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link5.stl" scale="0.001 0.001 0.001" />
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.05642 -0.00217 0.00002" rpy="0 0 0" />
      <mass value="0.44688" />
      <inertia ixx="1.0" ixy="0.0" ixz="0.0" iyy="1.0" iyz="0.0" izz="1.0" />
    </inertial>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link5" />
    <child link="link6" />
    <origin xyz="0.06300 0.04500 0.00000" rpy="0 0 0" />
    <axis xyz="0 1 0" />
    <limit velocity="6.5" effort="1000" lower="-1.5707963267948966" upper="1.5707963267948966" />
    <dynamics damping="0.7" />
  </joint>
  <link name="link6">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link6.stl" scale="0.001 0.001 0.001" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/link6.stl" scale="0.001 0.001 0.001" />
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.06831 -0.04457 0.00000" rpy="0 0 0" />
      <mass value="0.43273" />
      <inertia ixx="1.0" ixy="0.0" ixz="0.0" iyy="1.0" iyz="0.0" izz="1.0" />
    </inertial>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link6" />
    <child link="end_link" />
    <origin xyz="0.12300 -0.04500 0.00000" rpy="0 0 0" />
    <axis xyz="1 0 0" />
    <limit velocity="6.5" effort="1000" lower="-1.5707963267948966" upper="1.5707963267948966" />
    <dynamics damping="0.7" />
  </joint>
  <link name="end_link">
    <visual>
      <origin xyz="0.0 0.0 0.0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/end_link.stl" scale="0.001 0.001 0.001" />
      </geometry>
      <material name="grey" />
    </visual>
    <collision>
      <origin xyz="0.0 0.0 0.0" rpy="0 0 0" />
      <geometry>
        <mesh filename="meshes/end_link.stl" scale="0.001 0.001 0.001" />
      </geometry>
    </collision>
    <inertial>
      <origin xyz="0.00337 0.00000 0.00000" rpy="0 0 0" />
      <mass value="0.01919" />
      <inertia ixx="1.0" ixy="0.0" ixz="0.0" iyy="1.0" iyz="0.0" izz="1.0" />
    </inertial>
  </link>
  <link name="base_link" />
  <joint name="base_link-link1" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0" />
    <parent link="base_link" />
    <child link="link1" />
  </joint>
  <!-- grasplog: tool0 = flange at joint6 (end_link origin), +z out of the flange (end_link +x) -->
  <joint name="end_link-tool0" type="fixed">
    <parent link="end_link" />
    <child link="tool0" />
    <origin xyz="0 0 0" rpy="0 1.5707963267948966 0" />
  </joint>
  <link name="tool0" />
  <!-- grasplog: gripper = point between the fingertips, 0.147 m from the flange (ROBOTIS gripper: end_link->gripper_main_link 0.007 + ->end_effector_link 0.140); +z approach, +x closing axis (end_link +y) -->
  <joint name="tool0-gripper" type="fixed">
    <parent link="tool0" />
    <child link="gripper" />
    <origin xyz="0 0 0.147" rpy="0 0 1.5707963267948966" />
  </joint>
  <link name="gripper" />
  <!-- grasplog: camera_link of the ROBOTIS gripper URDF (gripper_main_link + (0.070, 0.032, 0.052)), for eye-in-hand -->
  <joint name="end_link-camera_link" type="fixed">
    <parent link="end_link" />
    <child link="camera_link" />
    <origin xyz="0.077 0.032 0.052" rpy="0 0 0" />
  </joint>
  <link name="camera_link" />
</robot>
