<?xml version="1.0"?>
<!-- written by tools/fixtures/embodiment/make_robots.py; AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) -->
<robot name="piper_bimanual">
  <link name="world"/>
  <link name="left_base_link"/>
  <!-- left arm base at y = 0.3 m (bimanual layout, arms 0.6 m apart) -->
  <joint name="left_mount_joint" type="fixed">
    <parent link="world"/>
    <child link="left_base_link"/>
    <origin xyz="0 0.3 0" rpy="0 0 0"/>
  </joint>
  <link name="left_link1"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 1: a=0, alpha=0, d=0.123, theta_offset=0 -->
  <joint name="left_joint1" type="revolute">
    <parent link="left_base_link"/>
    <child link="left_link1"/>
    <origin xyz="0 0 0.123" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.618" upper="2.618" effort="100" velocity="3"/>
  </joint>
  <link name="left_link2"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 2: a=0, alpha=-1.5707963268, d=0, theta_offset=-3.0058060378 -->
  <joint name="left_joint2" type="revolute">
    <parent link="left_link1"/>
    <child link="left_link2"/>
    <origin xyz="0 0 0" rpy="1.5707963268 -0.1357866158 -3.1415926536"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="3.14" effort="100" velocity="3"/>
  </joint>
  <link name="left_link3"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 3: a=0.28503, alpha=0, d=0, theta_offset=-1.7938494052 -->
  <joint name="left_joint3" type="revolute">
    <parent link="left_link2"/>
    <child link="left_link3"/>
    <origin xyz="0.28503 0 0" rpy="0 0 -1.7938494052"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.697" upper="0" effort="100" velocity="3"/>
  </joint>
  <link name="left_link4"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 4: a=-0.021984, alpha=1.5707963268, d=0.25075, theta_offset=0 -->
  <joint name="left_joint4" type="revolute">
    <parent link="left_link3"/>
    <child link="left_link4"/>
    <origin xyz="-0.021984 -0.25075 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.832" upper="1.832" effort="100" velocity="3"/>
  </joint>
  <link name="left_link5"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 5: a=0, alpha=-1.5707963268, d=0, theta_offset=0 -->
  <joint name="left_joint5" type="revolute">
    <parent link="left_link4"/>
    <child link="left_link5"/>
    <origin xyz="0 0 0" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.22" upper="1.22" effort="100" velocity="3"/>
  </joint>
  <link name="left_link6"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 6: a=0, alpha=1.5707963268, d=0.091, theta_offset=0 -->
  <joint name="left_joint6" type="revolute">
    <parent link="left_link5"/>
    <child link="left_link6"/>
    <origin xyz="0 -0.091 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="100" velocity="3"/>
  </joint>
  <link name="left_hand"/>
  <!-- Piper gripper at the joint-6 frame (piper_description) -->
  <joint name="left_hand_joint" type="fixed">
    <parent link="left_link6"/>
    <child link="left_hand"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="left_finger1"/>
  <!-- finger 1: opening 0..0.035 m each side -->
  <joint name="left_finger_joint1" type="prismatic">
    <parent link="left_hand"/>
    <child link="left_finger1"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.035" effort="20" velocity="0.2"/>
  </joint>
  <link name="left_fingertip1"/>
  <joint name="left_fingertip_joint1" type="fixed">
    <parent link="left_finger1"/>
    <child link="left_fingertip1"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
  </joint>
  <link name="left_finger2"/>
  <!-- finger 2: opening 0..0.035 m each side -->
  <joint name="left_finger_joint2" type="prismatic">
    <parent link="left_hand"/>
    <child link="left_finger2"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.035" effort="20" velocity="0.2"/>
    <mimic joint="left_finger_joint1" multiplier="1" offset="0"/>
  </joint>
  <link name="left_fingertip2"/>
  <joint name="left_fingertip_joint2" type="fixed">
    <parent link="left_finger2"/>
    <child link="left_fingertip2"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
  </joint>
  <link name="left_tcp"/>
  <joint name="left_tcp_joint" type="fixed">
    <parent link="left_hand"/>
    <child link="left_tcp"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
  </joint>
  <link name="right_base_link"/>
  <!-- right arm base at y = -0.3 m (bimanual layout, arms 0.6 m apart) -->
  <joint name="right_mount_joint" type="fixed">
    <parent link="world"/>
    <child link="right_base_link"/>
    <origin xyz="0 -0.3 0" rpy="0 0 0"/>
  </joint>
  <link name="right_link1"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 1: a=0, alpha=0, d=0.123, theta_offset=0 -->
  <joint name="right_joint1" type="revolute">
    <parent link="right_base_link"/>
    <child link="right_link1"/>
    <origin xyz="0 0 0.123" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.618" upper="2.618" effort="100" velocity="3"/>
  </joint>
  <link name="right_link2"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 2: a=0, alpha=-1.5707963268, d=0, theta_offset=-3.0058060378 -->
  <joint name="right_joint2" type="revolute">
    <parent link="right_link1"/>
    <child link="right_link2"/>
    <origin xyz="0 0 0" rpy="1.5707963268 -0.1357866158 -3.1415926536"/>
    <axis xyz="0 0 1"/>
    <limit lower="0" upper="3.14" effort="100" velocity="3"/>
  </joint>
  <link name="right_link3"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 3: a=0.28503, alpha=0, d=0, theta_offset=-1.7938494052 -->
  <joint name="right_joint3" type="revolute">
    <parent link="right_link2"/>
    <child link="right_link3"/>
    <origin xyz="0.28503 0 0" rpy="0 0 -1.7938494052"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.697" upper="0" effort="100" velocity="3"/>
  </joint>
  <link name="right_link4"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 4: a=-0.021984, alpha=1.5707963268, d=0.25075, theta_offset=0 -->
  <joint name="right_joint4" type="revolute">
    <parent link="right_link3"/>
    <child link="right_link4"/>
    <origin xyz="-0.021984 -0.25075 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.832" upper="1.832" effort="100" velocity="3"/>
  </joint>
  <link name="right_link5"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 5: a=0, alpha=-1.5707963268, d=0, theta_offset=0 -->
  <joint name="right_joint5" type="revolute">
    <parent link="right_link4"/>
    <child link="right_link5"/>
    <origin xyz="0 0 0" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.22" upper="1.22" effort="100" velocity="3"/>
  </joint>
  <link name="right_link6"/>
  <!-- AgileX Piper-style 6-DoF arm, modified DH from AgileX piper_sdk forward kinematics (a2 = 0.28503, a3 = -0.021984, d1 = 0.123, d4 = 0.25075, d6 = 0.091 m; theta offsets -172.22 and -102.78 deg on joints 2 and 3) row 6: a=0, alpha=1.5707963268, d=0.091, theta_offset=0 -->
  <joint name="right_joint6" type="revolute">
    <parent link="right_link5"/>
    <child link="right_link6"/>
    <origin xyz="0 -0.091 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="100" velocity="3"/>
  </joint>
  <link name="right_hand"/>
  <!-- Piper gripper at the joint-6 frame (piper_description) -->
  <joint name="right_hand_joint" type="fixed">
    <parent link="right_link6"/>
    <child link="right_hand"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="right_finger1"/>
  <!-- finger 1: opening 0..0.035 m each side -->
  <joint name="right_finger_joint1" type="prismatic">
    <parent link="right_hand"/>
    <child link="right_finger1"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.035" effort="20" velocity="0.2"/>
  </joint>
  <link name="right_fingertip1"/>
  <joint name="right_fingertip_joint1" type="fixed">
    <parent link="right_finger1"/>
    <child link="right_fingertip1"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
  </joint>
  <link name="right_finger2"/>
  <!-- finger 2: opening 0..0.035 m each side -->
  <joint name="right_finger_joint2" type="prismatic">
    <parent link="right_hand"/>
    <child link="right_finger2"/>
    <origin xyz="0 0 0.04" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.035" effort="20" velocity="0.2"/>
    <mimic joint="right_finger_joint1" multiplier="1" offset="0"/>
  </joint>
  <link name="right_fingertip2"/>
  <joint name="right_fingertip_joint2" type="fixed">
    <parent link="right_finger2"/>
    <child link="right_fingertip2"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
  </joint>
  <link name="right_tcp"/>
  <joint name="right_tcp_joint" type="fixed">
    <parent link="right_hand"/>
    <child link="right_tcp"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
  </joint>
</robot>
