<?xml version="1.0"?>
<robot name="synergy_default_hand">
  <link name="palm">
    <visual><origin xyz="0.045 0 0" rpy="0 0 0"/><geometry><box size="0.095 0.085 0.025"/></geometry></visual>
    <collision><origin xyz="0.045 0 0" rpy="0 0 0"/><geometry><box size="0.095 0.085 0.025"/></geometry></collision>
    <inertial><mass value="0.3"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-4"/></inertial>
  </link>
  <link name="thumb_base">
    <visual>
      <origin xyz="0.00050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.00100" radius="0.01000"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.00050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.00100" radius="0.01000"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="thumb_abd" type="revolute">
    <parent link="palm"/>
    <child link="thumb_base"/>
    <origin xyz="0.02500 0.03000 -0.01200" rpy="-1.100000 0.450000 0.785398"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.3000" upper="1.2000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="thumb_link1">
    <visual>
      <origin xyz="0.02300 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.04600" radius="0.01000"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.02300 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.04600" radius="0.01000"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="thumb_flex1" type="revolute">
    <parent link="thumb_base"/>
    <child link="thumb_link1"/>
    <origin xyz="0.00000 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.3000" upper="1.0000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="thumb_link2">
    <visual>
      <origin xyz="0.01700 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.03400" radius="0.00900"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01700 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.03400" radius="0.00900"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="thumb_flex2" type="revolute">
    <parent link="thumb_link1"/>
    <child link="thumb_link2"/>
    <origin xyz="0.04600 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.2000" upper="1.1000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="thumb_link3">
    <visual>
      <origin xyz="0.01400 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02800" radius="0.00800"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01400 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02800" radius="0.00800"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="thumb_flex3" type="revolute">
    <parent link="thumb_link2"/>
    <child link="thumb_link3"/>
    <origin xyz="0.03400 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.2000" upper="1.4000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="thumb_tip"/>
  <joint name="thumb_tip_joint" type="fixed">
    <parent link="thumb_link3"/>
    <child link="thumb_tip"/>
    <origin xyz="0.02800 0 0" rpy="0 0 0"/>
  </joint>
  <link name="index_base">
    <visual>
      <origin xyz="0.00050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.00100" radius="0.00900"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.00050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.00100" radius="0.00900"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="index_abd" type="revolute">
    <parent link="palm"/>
    <child link="index_base"/>
    <origin xyz="0.09500 0.02600 0.00000" rpy="0.000000 0.000000 0.087266"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.3500" upper="0.3500" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="index_link1">
    <visual>
      <origin xyz="0.02300 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.04600" radius="0.00900"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.02300 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.04600" radius="0.00900"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="index_flex1" type="revolute">
    <parent link="index_base"/>
    <child link="index_link1"/>
    <origin xyz="0.00000 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.3000" upper="1.6000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="index_link2">
    <visual>
      <origin xyz="0.01400 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02800" radius="0.00810"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01400 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02800" radius="0.00810"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="index_flex2" type="revolute">
    <parent link="index_link1"/>
    <child link="index_link2"/>
    <origin xyz="0.04600 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0000" upper="1.9000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="index_link3">
    <visual>
      <origin xyz="0.01200 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02400" radius="0.00720"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01200 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02400" radius="0.00720"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="index_flex3" type="revolute">
    <parent link="index_link2"/>
    <child link="index_link3"/>
    <origin xyz="0.02800 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0000" upper="1.5000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="index_tip"/>
  <joint name="index_tip_joint" type="fixed">
    <parent link="index_link3"/>
    <child link="index_tip"/>
    <origin xyz="0.02400 0 0" rpy="0 0 0"/>
  </joint>
  <link name="middle_base">
    <visual>
      <origin xyz="0.00050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.00100" radius="0.00900"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.00050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.00100" radius="0.00900"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="middle_abd" type="revolute">
    <parent link="palm"/>
    <child link="middle_base"/>
    <origin xyz="0.09800 0.00400 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.3500" upper="0.3500" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="middle_link1">
    <visual>
      <origin xyz="0.02500 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.05000" radius="0.00900"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.02500 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.05000" radius="0.00900"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="middle_flex1" type="revolute">
    <parent link="middle_base"/>
    <child link="middle_link1"/>
    <origin xyz="0.00000 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.3000" upper="1.6000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="middle_link2">
    <visual>
      <origin xyz="0.01600 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.03200" radius="0.00810"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01600 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.03200" radius="0.00810"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="middle_flex2" type="revolute">
    <parent link="middle_link1"/>
    <child link="middle_link2"/>
    <origin xyz="0.05000 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0000" upper="1.9000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="middle_link3">
    <visual>
      <origin xyz="0.01250 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02500" radius="0.00720"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01250 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02500" radius="0.00720"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="middle_flex3" type="revolute">
    <parent link="middle_link2"/>
    <child link="middle_link3"/>
    <origin xyz="0.03200 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0000" upper="1.5000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="middle_tip"/>
  <joint name="middle_tip_joint" type="fixed">
    <parent link="middle_link3"/>
    <child link="middle_tip"/>
    <origin xyz="0.02500 0 0" rpy="0 0 0"/>
  </joint>
  <link name="ring_base">
    <visual>
      <origin xyz="0.00050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.00100" radius="0.00850"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.00050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.00100" radius="0.00850"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="ring_abd" type="revolute">
    <parent link="palm"/>
    <child link="ring_base"/>
    <origin xyz="0.09300 -0.01700 0.00000" rpy="0.000000 0.000000 -0.087266"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.3500" upper="0.3500" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="ring_link1">
    <visual>
      <origin xyz="0.02350 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.04700" radius="0.00850"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.02350 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.04700" radius="0.00850"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="ring_flex1" type="revolute">
    <parent link="ring_base"/>
    <child link="ring_link1"/>
    <origin xyz="0.00000 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.3000" upper="1.6000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="ring_link2">
    <visual>
      <origin xyz="0.01500 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.03000" radius="0.00765"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01500 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.03000" radius="0.00765"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="ring_flex2" type="revolute">
    <parent link="ring_link1"/>
    <child link="ring_link2"/>
    <origin xyz="0.04700 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0000" upper="1.9000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="ring_link3">
    <visual>
      <origin xyz="0.01200 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02400" radius="0.00680"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01200 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02400" radius="0.00680"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="ring_flex3" type="revolute">
    <parent link="ring_link2"/>
    <child link="ring_link3"/>
    <origin xyz="0.03000 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0000" upper="1.5000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="ring_tip"/>
  <joint name="ring_tip_joint" type="fixed">
    <parent link="ring_link3"/>
    <child link="ring_tip"/>
    <origin xyz="0.02400 0 0" rpy="0 0 0"/>
  </joint>
  <link name="pinky_base">
    <visual>
      <origin xyz="0.00050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.00100" radius="0.00800"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.00050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.00100" radius="0.00800"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="pinky_abd" type="revolute">
    <parent link="palm"/>
    <child link="pinky_base"/>
    <origin xyz="0.08300 -0.03600 0.00000" rpy="0.000000 0.000000 -0.174533"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.3500" upper="0.3500" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="pinky_link1">
    <visual>
      <origin xyz="0.01900 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.03800" radius="0.00800"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01900 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.03800" radius="0.00800"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="pinky_flex1" type="revolute">
    <parent link="pinky_base"/>
    <child link="pinky_link1"/>
    <origin xyz="0.00000 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="-0.3000" upper="1.6000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="pinky_link2">
    <visual>
      <origin xyz="0.01150 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02300" radius="0.00720"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01150 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02300" radius="0.00720"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="pinky_flex2" type="revolute">
    <parent link="pinky_link1"/>
    <child link="pinky_link2"/>
    <origin xyz="0.03800 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0000" upper="1.9000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="pinky_link3">
    <visual>
      <origin xyz="0.01050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02100" radius="0.00640"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.01050 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder length="0.02100" radius="0.00640"/></geometry>
    </collision>
    <inertial><mass value="0.02"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="pinky_flex3" type="revolute">
    <parent link="pinky_link2"/>
    <child link="pinky_link3"/>
    <origin xyz="0.02300 0.00000 0.00000" rpy="0.000000 0.000000 0.000000"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0000" upper="1.5000" effort="2.0" velocity="6.0"/>
  </joint>
  <link name="pinky_tip"/>
  <joint name="pinky_tip_joint" type="fixed">
    <parent link="pinky_link3"/>
    <child link="pinky_tip"/>
    <origin xyz="0.02100 0 0" rpy="0 0 0"/>
  </joint>
</robot>
