<!--
  Vergence's own model of a WidowX-class 5-DOF arm with a parallel gripper on a table top.

  Written from the published parameters of the Interbotix / Trossen WidowX-250 (5-DOF, codename wx250),
  the arm class of paper 000 (Tostado et al., "3D gaze cursor", WidowX 5-DOF with parallel gripper).
  Primitive geoms (capsules, boxes) stand in for the vendor's meshes; no vendor file is copied.

  Sources of the numbers (cited again next to each value):
    [U] Interbotix interbotix_ros_manipulators, interbotix_xsarm_descriptions/urdf/wx250.urdf.xacro:
        joint origins, axes, link masses, centres of mass and inertia tensors, joint friction/damping.
    [T] Trossen Robotics, interbotix_xsarms_docs, docs/specifications/wx250.rst: 5 DOF, 650 mm reach,
        8 servos (shoulder IDs 2+3 and elbow IDs 4+5 are doubled), firmware joint limits, gripper
        30-74 mm, product-of-exponentials home pose M = [0.458325, 0, 0.36065] m.
    [C] Interbotix interbotix_xsarm_control/config/wx250.yaml: Velocity_Limit 131 x 0.229 rev/min
        = 30 rev/min = pi rad/s for every servo (also the URDF velocity limit, pi rad/s).
    [R] ROBOTIS e-Manual: XM430-W350 stall torque 4.1 N m at 12 V (46 rev/min no load, gear 353.5:1);
        XL430-W250 stall torque 1.5 N m at 12 V (61 rev/min no load, gear 258.5:1).
    [P] Paper 000: WidowX 5 DOF, parallel gripper with 500 g holding strength, 40 x 30 x 20 cm volume.
  Servo assignment (assumption from [T], which names XM430-W350 and XL430-W250 and 8 servos):
  waist, 2x shoulder, 2x elbow, wrist angle on XM430-W350; wrist rotate and gripper on XL430-W250.

  Frames. MuJoCo works in metres; Vergence's boundary is centimetres (sim/arm_sim.py converts).
  World: x to the participant's right, y away from the robot towards the participant (who sits at
  y ~ +0.75 m looking towards -y), z up; the table top is z = 0 and the arm base sits at the origin.
  Inside the arm every body uses the vendor's URDF convention (x forward along the arm, y left,
  z up), so the link offsets below are the published numbers unchanged; the base is turned +90 deg
  about z so that the arm's forward (waist = 0) points at +y, into the work volume.

  Servo model. Each joint has a position actuator whose force is clipped at the stall torque [R]
  (doubled servos: twice that), with kp = stall torque / 0.1 rad (full torque at 5.7 deg of error)
  and critical damping (dampratio 1), which keeps the tracked end point from overshooting the
  set-point speed. Gravity compensation (gravcomp + actuatorgravcomp) stands for the servo's
  integral action: it is routed through the actuator and clipped together with it at the stall
  torque (joint actuatorfrcrange), so the arm still cannot lift more than its servos can.
  Armature (reflected rotor inertia) is not published: estimated as rotor ~1e-7 kg m2 x gear^2,
  i.e. 0.012 kg m2 per XM430-W350 and 0.01 kg m2 per XL430-W250.
  The URDF's massless frame links (ee_arm, fingers, ee_gripper, each with a dummy 0.001 kg m2
  inertia) are kept only as offsets, not as bodies: their dummy inertia would dominate the wrist.

  Contacts. contype/conaffinity bits: 1 = environment (table, objects), 2 = arm. Arm geoms
  (contype 2, conaffinity 1) touch the table and objects but never each other; objects and the
  table (contype 1, conaffinity 3) touch everything. Elliptic cones with impratio 10 resist slip
  in a grasp. Graspable objects are added by sim/arm_model.py (MjSpec), not here.
-->
<mujoco model="vergence_widowx_class">
  <compiler angle="radian" autolimits="true"/>

  <!-- 2 ms step, implicit-in-velocity integration (stable with stiff position servos). -->
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>

  <visual>
    <global azimuth="-120" elevation="-25"/>
    <headlight diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0 0 0"/>
  </visual>

  <statistic center="0 0.25 0.15" extent="0.6"/>

  <default>
    <default class="arm">
      <!-- [U] <dynamics friction="0.1" damping="0.1"/> on every joint. -->
      <joint frictionloss="0.1" damping="0.1" actuatorgravcomp="true"/>
      <geom contype="2" conaffinity="1" group="1" rgba="0.12 0.12 0.12 1" friction="1 0.005 0.0001"/>
      <position dampratio="1" inheritrange="1"/>
      <default class="xm430">
        <!-- [R] XM430-W350: 4.1 N m stall at 12 V. -->
        <joint armature="0.012" actuatorfrcrange="-4.1 4.1"/>
        <position kp="41" forcerange="-4.1 4.1"/>
      </default>
      <default class="xm430_dual">
        <!-- [T] shoulder (IDs 2+3) and elbow (IDs 4+5) are driven by two XM430-W350 each. -->
        <joint armature="0.024" actuatorfrcrange="-8.2 8.2"/>
        <position kp="82" forcerange="-8.2 8.2"/>
      </default>
      <default class="xl430">
        <!-- [R] XL430-W250: 1.5 N m stall at 12 V. -->
        <joint armature="0.01" actuatorfrcrange="-1.5 1.5"/>
        <position kp="15" forcerange="-1.5 1.5"/>
      </default>
      <default class="finger">
        <!-- [U] finger_limit_effort 5 N; with friction 1 on two pads that holds ~0.5 kg, the 500 g of [P]. -->
        <joint type="slide" axis="0 1 0" armature="0.1" frictionloss="0.05" damping="0.1"
               actuatorfrcrange="-5 5"/>
        <position kp="200" forcerange="-5 5"/>
        <geom rgba="0.25 0.25 0.25 1" friction="1.2 0.005 0.0001" condim="4"/>
      </default>
      <default class="servo">
        <geom rgba="0.3 0.3 0.32 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light name="top" pos="0 0.2 1.5" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6"/>

    <!-- The table top: its upper surface is z = 0. A plane collides as an infinite half-space, the
         size is the drawn extent (0.9 x 0.7 m) around the arm and the work volume. -->
    <geom name="table" type="plane" size="0.45 0.35 0.01" pos="0 0.2 0" rgba="0.62 0.52 0.40 1"
          contype="1" conaffinity="3" friction="1 0.005 0.0001" group="0"/>

    <!-- base_link: welded to the table at the origin, turned +90 deg about z (forward = +y). -->
    <body name="base_link" pos="0 0 0" quat="0.70710678 0 0 0.70710678" childclass="arm">
      <!-- [U] base_link inertial: m 0.538736 kg, com (-0.0380446 0.000613892 0.0193354);
           tensor rotated by the URDF's rpy (0 0 pi/2) into the link frame. -->
      <inertial pos="-0.0380446 0.000613892 0.0193354" mass="0.538736"
                fullinertia="0.0006921 0.002115 0.002524 1.635e-05 -4.642e-05 6.998e-07"/>
      <geom name="base_plate" type="box" size="0.06 0.055 0.006" pos="-0.02 0 0.006"/>
      <geom name="base_housing" class="servo" type="cylinder" size="0.045 0.03" pos="0 0 0.036"/>

      <!-- [U] waist joint origin xyz (0 0 0.072), axis z; [T] limits -180..180 deg. -->
      <body name="shoulder_link" pos="0 0 0.072" gravcomp="1">
        <!-- [U] m 0.480879 kg, com (2.23482e-05 4.14609e-05 0.0066287). -->
        <inertial pos="2.23482e-05 4.14609e-05 0.0066287" mass="0.480879"
                  fullinertia="0.0005557 0.000379 0.0005889 -2.2e-09 -1.225e-06 -3.561e-07"/>
        <joint name="waist" class="xm430" axis="0 0 1" range="-3.14158 3.14158"/>
        <geom name="shoulder_turntable" type="cylinder" size="0.04 0.012" pos="0 0 0.006"/>
        <geom name="shoulder_servos" class="servo" type="box" size="0.022 0.045 0.02" pos="0 0 0.036"/>

        <!-- [U] shoulder joint origin xyz (0 0 0.03865), axis y; [T] limits -108..114 deg. -->
        <body name="upper_arm_link" pos="0 0 0.03865" gravcomp="1">
          <!-- [U] m 0.430811 kg, com (0.0171605 2.725e-07 0.191323). -->
          <inertial pos="0.0171605 2.725e-07 0.191323" mass="0.430811"
                    fullinertia="0.003587 0.003463 0.0004566 1e-10 -0.0004272 -2e-10"/>
          <joint name="shoulder" class="xm430_dual" axis="0 1 0" range="-1.884956 1.989675"/>
          <!-- Straight link from the shoulder axis to the elbow axis, (0.04975, 0, 0.25) [U]. -->
          <geom name="upper_arm" type="capsule" size="0.02" fromto="0 0 0.02 0.04975 0 0.25"/>

          <!-- [U] elbow joint origin xyz (0.04975 0 0.25), axis y; [T] limits -108..93 deg. -->
          <body name="forearm_link" pos="0.04975 0 0.25" gravcomp="1">
            <!-- [U] m 0.297673 kg, com (0.153423 -0.0001179685 -0.000439). -->
            <inertial pos="0.153423 -0.0001179685 -0.000439" mass="0.297673"
                      fullinertia="5.757e-05 0.002176 0.002186 3.066e-06 0 0"/>
            <joint name="elbow" class="xm430_dual" axis="0 1 0" range="-1.884956 1.623156"/>
            <geom name="elbow_servos" class="servo" type="box" size="0.02 0.04 0.02" pos="0 0 0"/>
            <geom name="forearm" type="capsule" size="0.016" fromto="0.02 0 0 0.23 0 0"/>

            <!-- [U] wrist_angle joint origin xyz (0.25 0 0), axis y; [T] limits -100..123 deg. -->
            <body name="wrist_link" pos="0.25 0 0" gravcomp="1">
              <!-- [U] m 0.084957 kg, com (0.04236 -1.0663e-05 0.010577). -->
              <inertial pos="0.04236 -1.0663e-05 0.010577" mass="0.084957"
                        fullinertia="2.822e-05 3.082e-05 3.152e-05 -1.91e-08 -2.548e-06 2.3e-09"/>
              <joint name="wrist_angle" class="xm430" axis="0 1 0" range="-1.745329 2.146755"/>
              <!-- The servos sit above the link axis (the URDF centres of mass are +10 mm in z), so the
                   gripper can work level 1 cm above the table (the work volume's floor). -->
              <geom name="wrist_servo" class="servo" type="box" size="0.03 0.018 0.017" pos="0.03 0 0.009"/>

              <!-- [U] wrist_rotate joint origin xyz (0.065 0 0), axis x; [T] limits -180..180 deg. -->
              <body name="gripper_link" pos="0.065 0 0" gravcomp="1">
                <!-- [U] m 0.072885 kg, com (0.021631 2.516e-07 0.01141). -->
                <inertial pos="0.021631 2.516e-07 0.01141" mass="0.072885"
                          fullinertia="1.836e-05 2.537e-05 1.674e-05 0 -4.34e-07 0"/>
                <joint name="wrist_rotate" class="xl430" axis="1 0 0" range="-3.14158 3.14158"/>
                <geom name="gripper_servo" class="servo" type="box" size="0.02 0.023 0.017" pos="0.022 0 0.011"/>
                <!-- The calibration marker / gripper centre: [U] ee_arm 0.043 + ee_bar 0.023 +
                     ee_gripper 0.027575 = 0.093575 m along the gripper's x axis, the point of [T]'s
                     home pose M (0.04975 + 0.25 + 0.065 + 0.093575 = 0.458325 m). The site frame is
                     the gripper frame: its x axis is the approach direction. -->
                <site name="marker" pos="0.093575 0 0" size="0.006" rgba="1 0.1 0.1 1" group="2"/>

                <!-- [U] gripper_prop_link: ee_arm (0.043) + gripper joint (0.0055) = 0.0485 m, fixed
                     here (the servo horn turning the finger linkage is not modelled). -->
                <body name="gripper_prop_link" pos="0.0485 0 0" gravcomp="1">
                  <inertial pos="0.000846 -1.6817e-06 4.2e-05" mass="0.00434"
                            fullinertia="1.116e-06 5.923e-07 5.743e-07 0 4e-10 3.195e-07"/>
                  <geom name="gripper_horn" class="servo" type="cylinder" size="0.008 0.004"
                        quat="0.70710678 0 0.70710678 0"/>
                </body>

                <!-- [U] gripper_bar_link at ee_arm, 0.043 m. -->
                <body name="gripper_bar_link" pos="0.043 0 0" gravcomp="1">
                  <inertial pos="0.009687 8.177e-07 0.004962" mass="0.034199"
                            fullinertia="2.843e-05 7.412e-06 2.86e-05 8e-10 1.389e-06 -6e-10"/>
                  <geom name="gripper_bar" type="box" size="0.006 0.045 0.008" pos="0.017 0 0"/>

                  <!-- [U] fingers_link at ee_bar, 0.023 m: both fingers slide along y from there.
                       [U]/[T] finger travel 0.015..0.037 m from the centre (gripper 30..74 mm).
                       The pad's inner face sits 9 mm inside the finger frame, so the pads close to
                       a 12 mm gap and open to 56 mm. -->
                  <body name="left_finger_link" pos="0.023 0 0" gravcomp="1">
                    <!-- [U] m 0.016246 kg, com (0.013816 0 0). -->
                    <inertial pos="0.013816 0 0" mass="0.016246"
                              fullinertia="1.551e-06 4.731e-06 3.747e-06 4.56e-07 0 0"/>
                    <joint name="left_finger" class="finger" range="0.015 0.037"/>
                    <geom name="left_pad" class="finger" type="box" size="0.0225 0.004 0.008" pos="0.0225 -0.005 0"/>
                  </body>
                  <body name="right_finger_link" pos="0.023 0 0" gravcomp="1">
                    <inertial pos="0.013816 0 0" mass="0.016246"
                              fullinertia="1.551e-06 4.731e-06 3.747e-06 -4.56e-07 0 0"/>
                    <joint name="right_finger" class="finger" range="-0.037 -0.015"/>
                    <geom name="right_pad" class="finger" type="box" size="0.0225 0.004 0.008" pos="0.0225 0.005 0"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <equality>
    <!-- [U] right_finger mimics left_finger with multiplier -1. -->
    <joint name="finger_mimic" joint1="right_finger" joint2="left_finger" polycoef="0 -1 0 0 0"/>
  </equality>

  <actuator>
    <position name="waist" class="xm430" joint="waist"/>
    <position name="shoulder" class="xm430_dual" joint="shoulder"/>
    <position name="elbow" class="xm430_dual" joint="elbow"/>
    <position name="wrist_angle" class="xm430" joint="wrist_angle"/>
    <position name="wrist_rotate" class="xl430" joint="wrist_rotate"/>
    <!-- One XL430-W250 drives both fingers; the command is the left finger's travel [m]. -->
    <position name="gripper" class="finger" joint="left_finger"/>
  </actuator>
</mujoco>
