<?xml version="1.0"?>
<!-- written by tools/fixtures/embodiment/make_robots.py; Franka Emika Panda, modified DH from the Franka Control Interface documentation -->
<robot name="franka_panda">
  <link name="panda_link0"/>
  <link name="panda_link1"/>
  <!-- Franka Emika Panda, modified DH from the Franka Control Interface documentation row 1: a=0, alpha=0, d=0.333, theta_offset=0 -->
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <link name="panda_link2"/>
  <!-- Franka Emika Panda, modified DH from the Franka Control Interface documentation row 2: a=0, alpha=-1.5707963268, d=0, theta_offset=0 -->
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" effort="87" velocity="2.175"/>
  </joint>
  <link name="panda_link3"/>
  <!-- Franka Emika Panda, modified DH from the Franka Control Interface documentation row 3: a=0, alpha=1.5707963268, d=0.316, theta_offset=0 -->
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <link name="panda_link4"/>
  <!-- Franka Emika Panda, modified DH from the Franka Control Interface documentation row 4: a=0.0825, alpha=1.5707963268, d=0, theta_offset=0 -->
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87" velocity="2.175"/>
  </joint>
  <link name="panda_link5"/>
  <!-- Franka Emika Panda, modified DH from the Franka Control Interface documentation row 5: a=-0.0825, alpha=-1.5707963268, d=0.384, theta_offset=0 -->
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <link name="panda_link6"/>
  <!-- Franka Emika Panda, modified DH from the Franka Control Interface documentation row 6: a=0, alpha=1.5707963268, d=0, theta_offset=0 -->
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" effort="12" velocity="2.61"/>
  </joint>
  <link name="panda_link7"/>
  <!-- Franka Emika Panda, modified DH from the Franka Control Interface documentation row 7: a=0.088, alpha=1.5707963268, d=0, theta_offset=0 -->
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963268 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <link name="panda_flange"/>
  <!-- flange: d = 0.107 m (FCI documentation) -->
  <joint name="panda_flange_joint" type="fixed">
    <parent link="panda_link7"/>
    <child link="panda_flange"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
  <link name="panda_hand"/>
  <!-- Franka Hand mount: rpy (0, 0, -pi/4) at the flange (franka_description hand.xacro) -->
  <joint name="panda_hand_joint" type="fixed">
    <parent link="panda_flange"/>
    <child link="panda_hand"/>
    <origin xyz="0 0 0" rpy="0 0 -0.7853981634"/>
  </joint>
  <link name="panda_finger1"/>
  <!-- finger 1: opening 0..0.04 m each side -->
  <joint name="panda_finger_joint1" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_finger1"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="20" velocity="0.2"/>
  </joint>
  <link name="panda_fingertip1"/>
  <joint name="panda_fingertip_joint1" type="fixed">
    <parent link="panda_finger1"/>
    <child link="panda_fingertip1"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>
  <link name="panda_finger2"/>
  <!-- finger 2: opening 0..0.04 m each side -->
  <joint name="panda_finger_joint2" type="prismatic">
    <parent link="panda_hand"/>
    <child link="panda_finger2"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" effort="20" velocity="0.2"/>
    <mimic joint="panda_finger_joint1" multiplier="1" offset="0"/>
  </joint>
  <link name="panda_fingertip2"/>
  <joint name="panda_fingertip_joint2" type="fixed">
    <parent link="panda_finger2"/>
    <child link="panda_fingertip2"/>
    <origin xyz="0 0 0.045" rpy="0 0 0"/>
  </joint>
  <link name="panda_tcp"/>
  <joint name="panda_tcp_joint" type="fixed">
    <parent link="panda_hand"/>
    <child link="panda_tcp"/>
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
  </joint>
</robot>
