<?xml version="1.0"?>
<!-- written by tools/fixtures/embodiment/make_robots.py; Universal Robots UR5e, standard DH from UR's published 'DH parameters for calculations of kinematics' -->
<robot name="ur5e">
  <link name="base_link"/>
  <link name="ur5e_link1"/>
  <!-- Universal Robots UR5e, standard DH from UR's published 'DH parameters for calculations of kinematics': origin from row 0 (a=0.0, alpha=0, d=0.0); joint 1 limits -->
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="ur5e_link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2831853072" upper="6.2831853072" effort="150" velocity="3.1415926536"/>
  </joint>
  <link name="ur5e_link2"/>
  <!-- Universal Robots UR5e, standard DH from UR's published 'DH parameters for calculations of kinematics': origin from row 1 (a=0, alpha=1.5707963268, d=0.1625); joint 2 limits -->
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="ur5e_link1"/>
    <child link="ur5e_link2"/>
    <origin xyz="0 0 0.1625" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2831853072" upper="6.2831853072" effort="150" velocity="3.1415926536"/>
  </joint>
  <link name="ur5e_link3"/>
  <!-- Universal Robots UR5e, standard DH from UR's published 'DH parameters for calculations of kinematics': origin from row 2 (a=-0.425, alpha=0, d=0); joint 3 limits -->
  <joint name="elbow_joint" type="revolute">
    <parent link="ur5e_link2"/>
    <child link="ur5e_link3"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2831853072" upper="6.2831853072" effort="150" velocity="3.1415926536"/>
  </joint>
  <link name="ur5e_link4"/>
  <!-- Universal Robots UR5e, standard DH from UR's published 'DH parameters for calculations of kinematics': origin from row 3 (a=-0.3922, alpha=0, d=0); joint 4 limits -->
  <joint name="wrist_1_joint" type="revolute">
    <parent link="ur5e_link3"/>
    <child link="ur5e_link4"/>
    <origin xyz="-0.3922 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2831853072" upper="6.2831853072" effort="28" velocity="3.1415926536"/>
  </joint>
  <link name="ur5e_link5"/>
  <!-- Universal Robots UR5e, standard DH from UR's published 'DH parameters for calculations of kinematics': origin from row 4 (a=0, alpha=1.5707963268, d=0.1333); joint 5 limits -->
  <joint name="wrist_2_joint" type="revolute">
    <parent link="ur5e_link4"/>
    <child link="ur5e_link5"/>
    <origin xyz="0 0 0.1333" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2831853072" upper="6.2831853072" effort="28" velocity="3.1415926536"/>
  </joint>
  <link name="ur5e_link6"/>
  <!-- Universal Robots UR5e, standard DH from UR's published 'DH parameters for calculations of kinematics': origin from row 5 (a=0, alpha=-1.5707963268, d=0.0997); joint 6 limits -->
  <joint name="wrist_3_joint" type="revolute">
    <parent link="ur5e_link5"/>
    <child link="ur5e_link6"/>
    <origin xyz="0 0 0.0997" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2831853072" upper="6.2831853072" effort="28" velocity="3.1415926536"/>
  </joint>
  <link name="flange"/>
  <!-- tool flange: constant part of DH row 6 (d6 = 0.0996 m) -->
  <joint name="flange_joint" type="fixed">
    <parent link="ur5e_link6"/>
    <child link="flange"/>
    <origin xyz="0 0 0.0996" rpy="0 0 0"/>
  </joint>
  <link name="ur5e_hand"/>
  <!-- 2F-85-class gripper on the tool flange -->
  <joint name="ur5e_hand_joint" type="fixed">
    <parent link="flange"/>
    <child link="ur5e_hand"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="ur5e_finger1"/>
  <!-- finger 1: opening 0..0.0425 m each side -->
  <joint name="ur5e_finger_joint1" type="prismatic">
    <parent link="ur5e_hand"/>
    <child link="ur5e_finger1"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.0425" effort="20" velocity="0.2"/>
  </joint>
  <link name="ur5e_fingertip1"/>
  <joint name="ur5e_fingertip_joint1" type="fixed">
    <parent link="ur5e_finger1"/>
    <child link="ur5e_fingertip1"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>
  <link name="ur5e_finger2"/>
  <!-- finger 2: opening 0..0.0425 m each side -->
  <joint name="ur5e_finger_joint2" type="prismatic">
    <parent link="ur5e_hand"/>
    <child link="ur5e_finger2"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.0425" effort="20" velocity="0.2"/>
    <mimic joint="ur5e_finger_joint1" multiplier="1" offset="0"/>
  </joint>
  <link name="ur5e_fingertip2"/>
  <joint name="ur5e_fingertip_joint2" type="fixed">
    <parent link="ur5e_finger2"/>
    <child link="ur5e_fingertip2"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>
  <link name="ur5e_tcp"/>
  <joint name="ur5e_tcp_joint" type="fixed">
    <parent link="ur5e_hand"/>
    <child link="ur5e_tcp"/>
    <origin xyz="0 0 0.13" rpy="0 0 0"/>
  </joint>
</robot>
