<?xml version="1.0"?>
<!--
  Quanser SRV02 rotary servo with the flexible link (FLEXGAGE) and its strain gauge.

  Joints as flm/joint_states names them:
    hub   continuous, theta: the SRV02 output shaft (encoder angle), about z.
    link  revolute, alpha: the link's deflection measured by the strain gauge; its child frame
          link_chord points from the hub axis to the link tip (tip deflection = link_length * alpha).
  The visual link bends: four segments hang off the hub through the mimic joints link_bend_1..4,
  whose multipliers (0.34375, 0.5625, 0.375, 0.1875) place the segment ends on the clamped
  cantilever's static shape w(x) = l alpha (3 x^2 l - x^3) / (2 l^3), so the tip lies on link_chord
  (to first order in alpha) and the root leaves the hub tangentially.

  Table 1 (src/flm_core/model.py PHYSICAL_SPECS): link_length 0.42 m, link_mass 0.065 kg (four
  segments of 0.105 m and 0.01625 kg; their inertia about the hub is m l^2 / 3 = 0.003822 kg m^2,
  Table 1's J_link = 0.0038), J_eq = 0.0026 kg m^2 on the hub. The base's and hub's masses and the
  outer dimensions are not in Table 1: they are the SRV02's approximate catalogue figures, for the
  picture only.
-->
<robot name="flm_rig">
  <material name="srv02_grey"><color rgba="0.25 0.25 0.28 1.0"/></material>
  <material name="hub_silver"><color rgba="0.75 0.75 0.78 1.0"/></material>
  <material name="link_steel"><color rgba="0.55 0.65 0.80 1.0"/></material>
  <material name="gauge_orange"><color rgba="0.95 0.55 0.10 1.0"/></material>

  <link name="base_link">
    <visual>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><box size="0.15 0.15 0.12"/></geometry>
      <material name="srv02_grey"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <geometry><box size="0.15 0.15 0.12"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.06" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.00369" ixy="0" ixz="0" iyy="0.00369" iyz="0" izz="0.0045"/>
    </inertial>
  </link>

  <joint name="hub" type="continuous">
    <parent link="base_link"/>
    <child link="hub_link"/>
    <origin xyz="0 0 0.12" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <dynamics damping="0.004" friction="0.0"/>
  </joint>

  <link name="hub_link">
    <visual>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><cylinder radius="0.025" length="0.03"/></geometry>
      <material name="hub_silver"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <geometry><cylinder radius="0.025" length="0.03"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0 0 0.015" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="2.3125e-05" ixy="0" ixz="0" iyy="2.3125e-05" iyz="0" izz="0.0026"/>
    </inertial>
  </link>

  <joint name="link" type="revolute">
    <parent link="hub_link"/>
    <child link="link_chord"/>
    <origin xyz="0 0 0.02" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963" upper="1.5707963" effort="0" velocity="100"/>
    <dynamics damping="0.0" friction="0.0"/>
  </joint>

  <!-- The chord from the hub axis to the tip: where the strain gauge says the tip is. -->
  <link name="link_chord"/>

  <joint name="link_tip_joint" type="fixed">
    <parent link="link_chord"/>
    <child link="link_tip"/>
    <origin xyz="0.42 0 0" rpy="0 0 0"/>
  </joint>

  <link name="link_tip"/>

  <joint name="link_bend_1" type="revolute">
    <parent link="hub_link"/>
    <child link="link_segment_1"/>
    <origin xyz="0 0 0.02" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963" upper="1.5707963" effort="0" velocity="100"/>
    <mimic joint="link" multiplier="0.34375" offset="0"/>
  </joint>

  <link name="link_segment_1">
    <visual>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <geometry><box size="0.105 0.002 0.02"/></geometry>
      <material name="link_steel"/>
    </visual>
    <collision>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <geometry><box size="0.105 0.002 0.02"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <mass value="0.01625"/>
      <inertia ixx="5.4708e-07" ixy="0" ixz="0" iyy="1.5472e-05" iyz="0" izz="1.4935e-05"/>
    </inertial>
  </link>

  <!-- The FLEXGAGE strain gauge, bonded near the clamped root of the link. -->
  <joint name="strain_gauge_joint" type="fixed">
    <parent link="link_segment_1"/>
    <child link="strain_gauge"/>
    <origin xyz="0.03 0.0015 0" rpy="0 0 0"/>
  </joint>

  <link name="strain_gauge">
    <visual>
      <geometry><box size="0.02 0.001 0.012"/></geometry>
      <material name="gauge_orange"/>
    </visual>
  </link>

  <joint name="link_bend_2" type="revolute">
    <parent link="link_segment_1"/>
    <child link="link_segment_2"/>
    <origin xyz="0.105 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963" upper="1.5707963" effort="0" velocity="100"/>
    <mimic joint="link" multiplier="0.5625" offset="0"/>
  </joint>

  <link name="link_segment_2">
    <visual>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <geometry><box size="0.105 0.002 0.02"/></geometry>
      <material name="link_steel"/>
    </visual>
    <collision>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <geometry><box size="0.105 0.002 0.02"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <mass value="0.01625"/>
      <inertia ixx="5.4708e-07" ixy="0" ixz="0" iyy="1.5472e-05" iyz="0" izz="1.4935e-05"/>
    </inertial>
  </link>

  <joint name="link_bend_3" type="revolute">
    <parent link="link_segment_2"/>
    <child link="link_segment_3"/>
    <origin xyz="0.105 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963" upper="1.5707963" effort="0" velocity="100"/>
    <mimic joint="link" multiplier="0.375" offset="0"/>
  </joint>

  <link name="link_segment_3">
    <visual>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <geometry><box size="0.105 0.002 0.02"/></geometry>
      <material name="link_steel"/>
    </visual>
    <collision>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <geometry><box size="0.105 0.002 0.02"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <mass value="0.01625"/>
      <inertia ixx="5.4708e-07" ixy="0" ixz="0" iyy="1.5472e-05" iyz="0" izz="1.4935e-05"/>
    </inertial>
  </link>

  <joint name="link_bend_4" type="revolute">
    <parent link="link_segment_3"/>
    <child link="link_segment_4"/>
    <origin xyz="0.105 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5707963" upper="1.5707963" effort="0" velocity="100"/>
    <mimic joint="link" multiplier="0.1875" offset="0"/>
  </joint>

  <link name="link_segment_4">
    <visual>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <geometry><box size="0.105 0.002 0.02"/></geometry>
      <material name="link_steel"/>
    </visual>
    <collision>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <geometry><box size="0.105 0.002 0.02"/></geometry>
    </collision>
    <inertial>
      <origin xyz="0.0525 0 0" rpy="0 0 0"/>
      <mass value="0.01625"/>
      <inertia ixx="5.4708e-07" ixy="0" ixz="0" iyy="1.5472e-05" iyz="0" izz="1.4935e-05"/>
    </inertial>
  </link>
</robot>
