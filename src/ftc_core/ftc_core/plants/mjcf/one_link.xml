<!-- The one-link robot of the paper's example (52) with its physical constants and without its
     artificial terms: a link of inertia T = 1 kg m^2 about the joint (a point-like mass m = 2.0387 kg
     at L = 0.5 m plus its own inertia about the centre of mass), m g L = E = 10 N m, viscous friction
     R = 0.1 N m s/rad, no contact. The motor is first order: its torque tau is the actuator's activation,
     W dtau/dt = v - K_m qdot - Q tau with W = 1, K_m = 0.2, Q = 1 (dynprm = W, K_m, Q), v the command. -->
<mujoco model="one_link_robot">
  <compiler angle="radian"/>
  <option timestep="0.001" integrator="RK4" gravity="0 0 -9.81"/>
  <worldbody>
    <body name="link">
      <joint name="joint1" type="hinge" axis="0 -1 0" damping="0.1"/>
      <inertial pos="0 0 -0.5" mass="2.038735983690112" diaginertia="0.490316004077472 0.490316004077472 0.01"/>
    </body>
  </worldbody>
  <actuator>
    <general name="motor" joint="joint1" dyntype="user" dynprm="1.0 0.2 1.0" gaintype="fixed" gainprm="1"
             biastype="none" actlimited="false" ctrllimited="false"/>
  </actuator>
</mujoco>
