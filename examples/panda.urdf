<?xml version="1.0"?>
<!-- A Franka Emika Panda for clearance's examples: the joint frames and limits follow the
     Panda's published kinematic parameters (modified Denavit-Hartenberg: d1 = 0.333,
     d3 = 0.316, a4 = 0.0825, a5 = -0.0825, d5 = 0.384, a7 = 0.088, flange 0.107); the
     collision shapes are clearance's own coarse cover of each link by spheres, cylinders and
     boxes, not the manufacturer's meshes. Metres and radians. -->
<robot name="panda">
  <link name="panda_link0">
    <collision><origin xyz="-0.04 0 0.07"/><geometry><cylinder radius="0.11" length="0.14"/></geometry></collision>
  </link>
  <link name="panda_link1">
    <collision><origin xyz="0 0 -0.17"/><geometry><sphere radius="0.075"/></geometry></collision>
    <collision><origin xyz="0 0 -0.09"/><geometry><sphere radius="0.075"/></geometry></collision>
    <collision><origin xyz="0 -0.02 0"/><geometry><sphere radius="0.07"/></geometry></collision>
  </link>
  <link name="panda_link2">
    <collision><origin xyz="0 -0.06 0.02"/><geometry><sphere radius="0.07"/></geometry></collision>
    <collision><origin xyz="0 -0.15 0"/><geometry><sphere radius="0.065"/></geometry></collision>
  </link>
  <link name="panda_link3">
    <collision><origin xyz="0 0 -0.12"/><geometry><sphere radius="0.065"/></geometry></collision>
    <collision><origin xyz="0.01 0 -0.05"/><geometry><sphere radius="0.065"/></geometry></collision>
    <collision><origin xyz="0.0825 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
  </link>
  <link name="panda_link4">
    <collision><origin xyz="0 0 0"/><geometry><sphere radius="0.065"/></geometry></collision>
    <collision><origin xyz="-0.07 0.07 0"/><geometry><sphere radius="0.06"/></geometry></collision>
  </link>
  <link name="panda_link5">
    <collision><origin xyz="0 0.03 -0.23"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 0.06 -0.15"/><geometry><sphere radius="0.05"/></geometry></collision>
    <collision><origin xyz="0 0.02 -0.07"/><geometry><sphere radius="0.05"/></geometry></collision>
    <collision><origin xyz="0 0 0"/><geometry><sphere radius="0.055"/></geometry></collision>
  </link>
  <link name="panda_link6">
    <collision><origin xyz="0 0 -0.01"/><geometry><sphere radius="0.055"/></geometry></collision>
    <collision><origin xyz="0.08 0.01 0"/><geometry><sphere radius="0.05"/></geometry></collision>
  </link>
  <link name="panda_link7">
    <collision><origin xyz="0 0 0.06"/><geometry><cylinder radius="0.05" length="0.06"/></geometry></collision>
  </link>
  <link name="panda_link8"/>
  <link name="panda_hand">
    <collision><origin xyz="0 0 0.03"/><geometry><box size="0.06 0.21 0.07"/></geometry></collision>
  </link>
  <link name="panda_leftfinger">
    <collision><origin xyz="0 0.01 0.025"/><geometry><box size="0.02 0.02 0.05"/></geometry></collision>
  </link>
  <link name="panda_rightfinger">
    <collision><origin xyz="0 -0.01 0.025"/><geometry><box size="0.02 0.02 0.05"/></geometry></collision>
  </link>
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/><child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/><child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/><child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/><child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" effort="87" velocity="2.175"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/><child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/><child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/><child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" effort="12" velocity="2.61"/>
  </joint>
  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/><child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
  <joint name="panda_hand_joint" type="fixed">
    <parent link="panda_link8"/><child link="panda_hand"/>
    <origin xyz="0 0 0" rpy="0 0 -0.7853981633974483"/>
  </joint>
  <joint name="panda_finger_joint1" type="prismatic">
    <parent link="panda_hand"/><child link="panda_leftfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="20" velocity="0.2"/>
  </joint>
  <joint name="panda_finger_joint2" type="prismatic">
    <parent link="panda_hand"/><child link="panda_rightfinger"/>
    <origin xyz="0 0 0.0584" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" effort="20" velocity="0.2"/>
    <mimic joint="panda_finger_joint1"/>
  </joint>
</robot>
