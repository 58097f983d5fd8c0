<!-- A one-link robot the scheme was not designed for: the same link and gravity as one_link.xml, but
     three times the viscous friction (R = 0.3), a dry (Coulomb) friction of 0.2 N m, a rotor armature
     of 0.05 kg m^2, and another motor (K_m = 0.5, Q = 1.5). -->
<mujoco model="one_link_robot_other">
  <compiler angle="radian"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="link">
      <joint name="joint1" type="hinge" axis="0 -1 0" damping="0.3" frictionloss="0.2" armature="0.05"/>
      <inertial pos="0 0 -0.5" mass="2.038735983690112" diaginertia="0.490316004077472 0.490316004077472 0.01"/>
    </body>
  </worldbody>
  <actuator>
    <general name="motor" joint="joint1" dyntype="user" dynprm="1.0 0.5 1.5" gaintype="fixed" gainprm="1"
             biastype="none" actlimited="false" ctrllimited="false"/>
  </actuator>
</mujoco>
