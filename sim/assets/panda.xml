<!--
  Franka Emika Panda (7-DOF, torque-controlled) on a table, with a wrist cuff at the flange.
  Written for Vergence from published parameters; every number's source is in sim/PANDA.md.

  Kinematics: Franka's published Denavit-Hartenberg parameters (Craig / modified convention),
  Franka Control Interface documentation, "Robot and interface specifications":
      joint  a [m]     d [m]   alpha [rad]
        1    0         0.333   0
        2    0         0       -pi/2
        3    0         0.316    pi/2
        4    0.0825    0        pi/2
        5   -0.0825    0.384   -pi/2
        6    0         0        pi/2
        7    0.088     0        pi/2
     flange  0         0.107    0
  Each body i sits in its parent at RotX(alpha) TransX(a) TransZ(d): pos = (a, -sin(alpha) d,
  cos(alpha) d), quat = RotX(alpha); the joint turns about the body's z axis. So the body
  frames are the DH frames and the home of link i's inertial parameters.

  Inertial parameters: Gaz, Cognetti, Oliva, Robuffo Giordano, De Luca, "Dynamic identification
  of the Franka Emika Panda robot with retrieval of feasible parameters using penalty-based
  optimization", IEEE Robotics and Automation Letters 4(4), 2019 (mass, centre of mass in the
  link frame, inertia about the centre of mass; fullinertia = Ixx Iyy Izz Ixy Ixz Iyz).

  Joint ranges and torque limits: Franka's datasheet (same documentation). Torque motors, gear 1,
  ctrlrange = +-limit: the controller's torque goes straight to the joint.

  Joint damping (0.5 Nms/rad) and armature (0.1 kg m^2, the rotor inertia seen through the gear)
  are not published by Franka: small stand-ins, see sim/PANDA.md. Geometry is simple capsules
  around the links (contact with the table only: contype 2 / conaffinity 1 for the arm,
  1 / 2 for the table, so links never collide with each other).
-->
<mujoco model="vergence_panda">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast"/>

  <default>
    <default class="panda">
      <joint axis="0 0 1" armature="0.1" damping="0.5"/>
      <geom type="capsule" contype="2" conaffinity="1" group="2" rgba="0.93 0.93 0.93 1" density="0"/>
      <motor gear="1" ctrllimited="true"/>
    </default>
  </default>

  <worldbody>
    <light name="top" pos="0.3 0 2.0" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <!-- Table top at z = 0 under the base and the workspace in front of it. -->
    <geom name="table" type="box" size="0.55 0.6 0.02" pos="0.35 0 -0.02" rgba="0.55 0.45 0.35 1"
          contype="1" conaffinity="2" group="0" friction="1 0.005 0.0001"/>

    <body name="link0" childclass="panda">
      <geom name="link0_geom" type="cylinder" size="0.08 0.07" pos="0 0 0.07" rgba="0.25 0.25 0.25 1"/>
      <body name="link1" pos="0 0 0.333">
        <inertial mass="4.970684" pos="0.003875 0.002081 -0.04762"
                  fullinertia="0.70337 0.70661 0.009117 -0.000139 0.006772 0.019169"/>
        <joint name="joint1" range="-2.8973 2.8973"/>
        <geom name="link1_geom" size="0.06" fromto="0 0 -0.19 0 0 -0.03"/>
        <body name="link2" quat="0.70710678 -0.70710678 0 0">
          <inertial mass="0.646926" pos="-0.003141 -0.02872 0.003495"
                    fullinertia="0.007962 0.02811 0.025995 -0.003925 0.010254 0.000704"/>
          <joint name="joint2" range="-1.7628 1.7628"/>
          <geom name="link2_geom" size="0.06" fromto="0 0 -0.06 0 -0.15 0"/>
          <body name="link3" pos="0 -0.316 0" quat="0.70710678 0.70710678 0 0">
            <inertial mass="3.228604" pos="0.027518 0.039252 -0.066502"
                      fullinertia="0.037242 0.036155 0.01083 -0.004761 -0.011396 -0.012805"/>
            <joint name="joint3" range="-2.8973 2.8973"/>
            <geom name="link3_geom" size="0.06" fromto="0 0 -0.15 0 0 0"/>
            <geom name="link3_elbow" size="0.055" fromto="0 0 0 0.0825 0 0"/>
            <body name="link4" pos="0.0825 0 0" quat="0.70710678 0.70710678 0 0">
              <inertial mass="3.587895" pos="-0.05317 0.104419 0.027454"
                        fullinertia="0.025853 0.019552 0.028323 0.007796 -0.001332 0.008641"/>
              <joint name="joint4" range="-3.0718 -0.0698"/>
              <geom name="link4_geom" size="0.055" fromto="0 0 0 -0.0825 0.09 0"/>
              <body name="link5" pos="-0.0825 0.384 0" quat="0.70710678 -0.70710678 0 0">
                <inertial mass="1.225946" pos="-0.011953 0.041065 -0.038437"
                          fullinertia="0.035549 0.029474 0.008627 -0.002117 -0.004037 0.000229"/>
                <joint name="joint5" range="-2.8973 2.8973"/>
                <geom name="link5_geom" size="0.05" fromto="0 0 -0.28 0 0 -0.04"/>
                <body name="link6" quat="0.70710678 0.70710678 0 0">
                  <inertial mass="1.666555" pos="0.060149 -0.014117 -0.010517"
                            fullinertia="0.001964 0.004354 0.005433 0.000109 -0.001158 0.000341"/>
                  <joint name="joint6" range="-0.0175 3.7525"/>
                  <geom name="link6_geom" size="0.045" fromto="0 0 0 0.088 0 0"/>
                  <body name="link7" pos="0.088 0 0" quat="0.70710678 0.70710678 0 0">
                    <inertial mass="0.735522" pos="0.010517 -0.004252 0.061597"
                              fullinertia="0.012516 0.010027 0.004815 -0.000428 -0.001196 -0.000741"/>
                    <joint name="joint7" range="-2.8973 2.8973"/>
                    <geom name="link7_geom" size="0.04" fromto="0 0 -0.03 0 0 0.09"/>
                    <!--
                      The wrist cuff (paper 001 sec. III-A: a velcro strap between the flange and the
                      participant's wrist), Vergence's own design: a 2 cm mount on the flange and a
                      ring whose axis is the flange's -y (the forearm's direction at home). The
                      `cuff` site, 5 cm beyond the flange, is the wrist centre: the controlled point.
                      0.3 kg (mount and strap), known to the controller. Visual only (no contact).
                    -->
                    <body name="cuff" pos="0 0 0.107">
                      <inertial mass="0.3" pos="0 0 0.035" diaginertia="0.0004 0.0004 0.0003"/>
                      <geom name="cuff_mount" type="cylinder" size="0.03 0.01" pos="0 0 0.01"
                            contype="0" conaffinity="0" rgba="0.25 0.25 0.25 1"/>
                      <geom name="cuff_ring" type="cylinder" size="0.045 0.03" pos="0 0 0.05"
                            quat="0.70710678 0.70710678 0 0" contype="0" conaffinity="0"
                            rgba="0.2 0.35 0.75 0.6"/>
                      <site name="cuff" pos="0 0 0.05" size="0.008" rgba="1 0.1 0.1 1" group="2"/>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <actuator>
    <motor class="panda" name="torque1" joint="joint1" ctrlrange="-87 87"/>
    <motor class="panda" name="torque2" joint="joint2" ctrlrange="-87 87"/>
    <motor class="panda" name="torque3" joint="joint3" ctrlrange="-87 87"/>
    <motor class="panda" name="torque4" joint="joint4" ctrlrange="-87 87"/>
    <motor class="panda" name="torque5" joint="joint5" ctrlrange="-12 12"/>
    <motor class="panda" name="torque6" joint="joint6" ctrlrange="-12 12"/>
    <motor class="panda" name="torque7" joint="joint7" ctrlrange="-12 12"/>
  </actuator>
</mujoco>
