<?xml version="1.0"?>
<!-- written by tools/fixtures/embodiment/make_robots.py; Sawyer-class 7-DoF arm: joint origins and limits as published in Rethink Robotics' sawyer_description URDF -->
<robot name="sawyer">
  <link name="right_arm_base_link"/>
  <link name="right_l0"/>
  <!-- right_j0: origin xyz [0, 0, 0.08] rpy ['0', '0', '0'] (sawyer_description) -->
  <joint name="right_j0" type="revolute">
    <parent link="right_arm_base_link"/>
    <child link="right_l0"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0503" upper="3.0503" effort="80" velocity="1.74"/>
  </joint>
  <link name="right_l1"/>
  <!-- right_j1: origin xyz [0.081, 0.05, 0.237] rpy ['-1.5707963268', '1.5707963268', '0'] (sawyer_description) -->
  <joint name="right_j1" type="revolute">
    <parent link="right_l0"/>
    <child link="right_l1"/>
    <origin xyz="0.081 0.05 0.237" rpy="-1.5707963268 1.5707963268 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.8095" upper="2.2736" effort="80" velocity="1.328"/>
  </joint>
  <link name="right_l2"/>
  <!-- right_j2: origin xyz [0, -0.14, 0.1425] rpy ['1.5707963268', '0', '0'] (sawyer_description) -->
  <joint name="right_j2" type="revolute">
    <parent link="right_l1"/>
    <child link="right_l2"/>
    <origin xyz="0 -0.14 0.1425" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0426" upper="3.0426" effort="40" velocity="1.957"/>
  </joint>
  <link name="right_l3"/>
  <!-- right_j3: origin xyz [0, -0.042, 0.26] rpy ['-1.5707963268', '0', '0'] (sawyer_description) -->
  <joint name="right_j3" type="revolute">
    <parent link="right_l2"/>
    <child link="right_l3"/>
    <origin xyz="0 -0.042 0.26" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0439" upper="3.0439" effort="40" velocity="1.957"/>
  </joint>
  <link name="right_l4"/>
  <!-- right_j4: origin xyz [0, -0.125, -0.1265] rpy ['1.5707963268', '0', '0'] (sawyer_description) -->
  <joint name="right_j4" type="revolute">
    <parent link="right_l3"/>
    <child link="right_l4"/>
    <origin xyz="0 -0.125 -0.1265" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9761" upper="2.9761" effort="9" velocity="3.485"/>
  </joint>
  <link name="right_l5"/>
  <!-- right_j5: origin xyz [0, 0.031, 0.275] rpy ['-1.5707963268', '0', '0'] (sawyer_description) -->
  <joint name="right_j5" type="revolute">
    <parent link="right_l4"/>
    <child link="right_l5"/>
    <origin xyz="0 0.031 0.275" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9761" upper="2.9761" effort="9" velocity="3.485"/>
  </joint>
  <link name="right_l6"/>
  <!-- right_j6: origin xyz [0, -0.11, 0.1053] rpy ['-1.5707963268', '-0.17453', '3.1416'] (sawyer_description) -->
  <joint name="right_j6" type="revolute">
    <parent link="right_l5"/>
    <child link="right_l6"/>
    <origin xyz="0 -0.11 0.1053" rpy="-1.5707963268 -0.17453 3.1416"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.7124" upper="4.7124" effort="9" velocity="4.545"/>
  </joint>
  <link name="right_hand"/>
  <!-- right_hand frame: xyz (0, 0, 0.0245), rpy (0, 0, pi/2) (sawyer_description) -->
  <joint name="right_hand_joint" type="fixed">
    <parent link="right_l6"/>
    <child link="right_hand"/>
    <origin xyz="0 0 0.0245" rpy="0 0 1.5707963268"/>
  </joint>
  <link name="right_gripper_hand"/>
  <!-- 2F-85-class gripper on the right_hand frame -->
  <joint name="right_gripper_hand_joint" type="fixed">
    <parent link="right_hand"/>
    <child link="right_gripper_hand"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="right_gripper_finger1"/>
  <!-- finger 1: opening 0..0.0425 m each side -->
  <joint name="right_gripper_finger_joint1" type="prismatic">
    <parent link="right_gripper_hand"/>
    <child link="right_gripper_finger1"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.0425" effort="20" velocity="0.2"/>
  </joint>
  <link name="right_gripper_fingertip1"/>
  <joint name="right_gripper_fingertip_joint1" type="fixed">
    <parent link="right_gripper_finger1"/>
    <child link="right_gripper_fingertip1"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>
  <link name="right_gripper_finger2"/>
  <!-- finger 2: opening 0..0.0425 m each side -->
  <joint name="right_gripper_finger_joint2" type="prismatic">
    <parent link="right_gripper_hand"/>
    <child link="right_gripper_finger2"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.0425" effort="20" velocity="0.2"/>
    <mimic joint="right_gripper_finger_joint1" multiplier="1" offset="0"/>
  </joint>
  <link name="right_gripper_fingertip2"/>
  <joint name="right_gripper_fingertip_joint2" type="fixed">
    <parent link="right_gripper_finger2"/>
    <child link="right_gripper_fingertip2"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
  </joint>
  <link name="right_gripper_tcp"/>
  <joint name="right_gripper_tcp_joint" type="fixed">
    <parent link="right_gripper_hand"/>
    <child link="right_gripper_tcp"/>
    <origin xyz="0 0 0.13" rpy="0 0 0"/>
  </joint>
</robot>
