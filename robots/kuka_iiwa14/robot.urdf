<?xml version="1.0"?>
<!-- written by tools/fixtures/embodiment/make_robots.py; KUKA LBR iiwa 14 R820, standard DH (d1 = 0.36, d3 = 0.42, d5 = 0.40, d7 = 0.126 m) from the KUKA LBR iiwa specification drawings -->
<robot name="kuka_iiwa14">
  <link name="iiwa_link0"/>
  <link name="iiwa_link1"/>
  <!-- KUKA LBR iiwa 14 R820, standard DH (d1 = 0.36, d3 = 0.42, d5 = 0.40, d7 = 0.126 m) from the KUKA LBR iiwa specification drawings: origin from row 0 (a=0.0, alpha=0, d=0.0); joint 1 limits -->
  <joint name="iiwa_joint1" type="revolute">
    <parent link="iiwa_link0"/>
    <child link="iiwa_link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597284" upper="2.9670597284" effort="320" velocity="1.4835298642"/>
  </joint>
  <link name="iiwa_link2"/>
  <!-- KUKA LBR iiwa 14 R820, standard DH (d1 = 0.36, d3 = 0.42, d5 = 0.40, d7 = 0.126 m) from the KUKA LBR iiwa specification drawings: origin from row 1 (a=0, alpha=-1.5707963268, d=0.36); joint 2 limits -->
  <joint name="iiwa_joint2" type="revolute">
    <parent link="iiwa_link1"/>
    <child link="iiwa_link2"/>
    <origin xyz="0 0 0.36" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951024" upper="2.0943951024" effort="320" velocity="1.4835298642"/>
  </joint>
  <link name="iiwa_link3"/>
  <!-- KUKA LBR iiwa 14 R820, standard DH (d1 = 0.36, d3 = 0.42, d5 = 0.40, d7 = 0.126 m) from the KUKA LBR iiwa specification drawings: origin from row 2 (a=0, alpha=1.5707963268, d=0); joint 3 limits -->
  <joint name="iiwa_joint3" type="revolute">
    <parent link="iiwa_link2"/>
    <child link="iiwa_link3"/>
    <origin xyz="0 0 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597284" upper="2.9670597284" effort="176" velocity="1.745329252"/>
  </joint>
  <link name="iiwa_link4"/>
  <!-- KUKA LBR iiwa 14 R820, standard DH (d1 = 0.36, d3 = 0.42, d5 = 0.40, d7 = 0.126 m) from the KUKA LBR iiwa specification drawings: origin from row 3 (a=0, alpha=1.5707963268, d=0.42); joint 4 limits -->
  <joint name="iiwa_joint4" type="revolute">
    <parent link="iiwa_link3"/>
    <child link="iiwa_link4"/>
    <origin xyz="0 0 0.42" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951024" upper="2.0943951024" effort="176" velocity="1.308996939"/>
  </joint>
  <link name="iiwa_link5"/>
  <!-- KUKA LBR iiwa 14 R820, standard DH (d1 = 0.36, d3 = 0.42, d5 = 0.40, d7 = 0.126 m) from the KUKA LBR iiwa specification drawings: origin from row 4 (a=0, alpha=-1.5707963268, d=0); joint 5 limits -->
  <joint name="iiwa_joint5" type="revolute">
    <parent link="iiwa_link4"/>
    <child link="iiwa_link5"/>
    <origin xyz="0 0 0" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9670597284" upper="2.9670597284" effort="110" velocity="2.2689280276"/>
  </joint>
  <link name="iiwa_link6"/>
  <!-- KUKA LBR iiwa 14 R820, standard DH (d1 = 0.36, d3 = 0.42, d5 = 0.40, d7 = 0.126 m) from the KUKA LBR iiwa specification drawings: origin from row 5 (a=0, alpha=-1.5707963268, d=0.4); joint 6 limits -->
  <joint name="iiwa_joint6" type="revolute">
    <parent link="iiwa_link5"/>
    <child link="iiwa_link6"/>
    <origin xyz="0 0 0.4" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.0943951024" upper="2.0943951024" effort="40" velocity="2.3561944902"/>
  </joint>
  <link name="iiwa_link7"/>
  <!-- KUKA LBR iiwa 14 R820, standard DH (d1 = 0.36, d3 = 0.42, d5 = 0.40, d7 = 0.126 m) from the KUKA LBR iiwa specification drawings: origin from row 6 (a=0, alpha=1.5707963268, d=0); joint 7 limits -->
  <joint name="iiwa_joint7" type="revolute">
    <parent link="iiwa_link6"/>
    <child link="iiwa_link7"/>
    <origin xyz="0 0 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.054326191" upper="3.054326191" effort="40" velocity="2.3561944902"/>
  </joint>
  <link name="iiwa_flange"/>
  <!-- media flange: constant part of DH row 7 (d7 = 0.126 m) -->
  <joint name="iiwa_flange_joint" type="fixed">
    <parent link="iiwa_link7"/>
    <child link="iiwa_flange"/>
    <origin xyz="0 0 0.126" rpy="0 0 0"/>
  </joint>
  <link name="iiwa_hand"/>
  <!-- 2F-85-class gripper on the media flange (Robotiq 2F-85 datasheet stroke) -->
  <joint name="iiwa_hand_joint" type="fixed">
    <parent link="iiwa_flange"/>
    <child link="iiwa_hand"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="iiwa_finger1"/>
  <!-- finger 1: opening 0..0.0425 m each side -->
  <joint name="iiwa_finger_joint1" type="prismatic">
    <parent link="iiwa_hand"/>
    <child link="iiwa_finger1"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.0425" effort="20" velocity="0.2"/>
  </joint>
  <link name="iiwa_fingertip1"/>
  <joint name="iiwa_fingertip_joint1" type="fixed">
    <parent link="iiwa_finger1"/>
    <child link="iiwa_fingertip1"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>
  <link name="iiwa_finger2"/>
  <!-- finger 2: opening 0..0.0425 m each side -->
  <joint name="iiwa_finger_joint2" type="prismatic">
    <parent link="iiwa_hand"/>
    <child link="iiwa_finger2"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.0425" effort="20" velocity="0.2"/>
    <mimic joint="iiwa_finger_joint1" multiplier="1" offset="0"/>
  </joint>
  <link name="iiwa_fingertip2"/>
  <joint name="iiwa_fingertip_joint2" type="fixed">
    <parent link="iiwa_finger2"/>
    <child link="iiwa_fingertip2"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>
  <link name="iiwa_tcp"/>
  <joint name="iiwa_tcp_joint" type="fixed">
    <parent link="iiwa_hand"/>
    <child link="iiwa_tcp"/>
    <origin xyz="0 0 0.13" rpy="0 0 0"/>
  </joint>
</robot>
