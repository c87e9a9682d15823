<?xml version="1.0"?>
<!-- A Crazyflie 2.x in "X" configuration for zenswarm's PyBullet back end (sim/pybullet_quad.py).
     The base carries the mass and inertia (load with URDF_USE_INERTIA_FROM_FILE); four massless
     rotor links sit at the motors, (+-L/sqrt2, +-L/sqrt2, 0) with L = 0.0397 m, in sim.cf2x's
     order: 0 front-left, 1 back-left, 2 back-right, 3 front-right; a massless link at the centre
     of mass takes the yaw torque. Body x forward, y left, z up. -->
<robot name="cf2x">
  <link name="base_link">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="0.027"/>
      <inertia ixx="1.4e-5" ixy="0.0" ixz="0.0" iyy="1.4e-5" iyz="0.0" izz="2.17e-5"/>
    </inertial>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry>
        <cylinder length="0.025" radius="0.06"/>
      </geometry>
    </collision>
  </link>
  <link name="rotor0"><inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="rotor0_joint" type="fixed"><parent link="base_link"/><child link="rotor0"/><origin rpy="0 0 0" xyz="0.028072 0.028072 0"/></joint>
  <link name="rotor1"><inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="rotor1_joint" type="fixed"><parent link="base_link"/><child link="rotor1"/><origin rpy="0 0 0" xyz="-0.028072 0.028072 0"/></joint>
  <link name="rotor2"><inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="rotor2_joint" type="fixed"><parent link="base_link"/><child link="rotor2"/><origin rpy="0 0 0" xyz="-0.028072 -0.028072 0"/></joint>
  <link name="rotor3"><inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="rotor3_joint" type="fixed"><parent link="base_link"/><child link="rotor3"/><origin rpy="0 0 0" xyz="0.028072 -0.028072 0"/></joint>
  <link name="center_of_mass"><inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <joint name="center_of_mass_joint" type="fixed"><parent link="base_link"/><child link="center_of_mass"/></joint>
</robot>
