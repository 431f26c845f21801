<!-- Planar pushing (the paper's section VI): a box with a movable internal weight on a table, pushed
     quasi-statically by a position-controlled cylindrical pusher (the manipulator's end effector).
     docs/push.md gives the reason for every value. The weight's position along the box's long axis (x)
     is the hidden centre-of-mass offset: the env moves it per world (batched body_ipos / body_inertia,
     kernels/push/world.py write_weight); here it sits at the centre. -->
<mujoco model="push">
  <!-- 5 ms steps: contact time constant 0.02 s = 4 steps (MuJoCo asks >= 2); over 3 random pushes (3.3 cm
       of motion) halving the step moves the outcome by 0.4 mm / 0.2 deg on average (max 2.6 mm / 0.7 deg),
       doubling it by 0.9 mm / 0.4 deg (docs/push.md). The elliptic friction
       cone: the pyramidal one is anisotropic in the table's axes, and a box with a centred weight pushed
       straight at its centre turned 2 deg at 0.3 rad of yaw and none at 0 (elliptic: none at any yaw,
       the same cost). Newton, up to 100 iterations: with 20, 1 world-step in ~40 000 of random pushes
       stopped early (0.5 mm off after 3 pushes), with 100 none did, at the same cost. -->
  <option timestep="0.005" gravity="0 0 -9.81" integrator="implicitfast" cone="elliptic" solver="Newton"
          iterations="100" ls_iterations="50"/>
  <compiler inertiafromgeom="true" angle="radian"/>
  <default>
    <geom condim="3" solref="0.02 1" solimp="0.95 0.99 0.001"/>
  </default>
  <worldbody>
    <!-- a wooden table: box-on-table sliding friction 0.3 (cardboard on wood) -->
    <geom name="table" type="plane" size="2 2 0.01" friction="0.3 0.005 0.0001"/>
    <body name="box" pos="0 0 0.03">
      <freejoint name="box"/>
      <!-- the box: 20 x 10 x 6 cm outside, 0.2 kg, its mass on its walls (shellinertia), walls 5 mm -->
      <geom name="shell" type="box" size="0.10 0.05 0.03" mass="0.2" shellinertia="true" friction="0.3 0.005 0.0001"/>
      <!-- the internal weight: a 7 x 4 x 3 cm steel block of 0.5 kg that never touches anything (it is
           held in place inside the box); the cavity is 19 cm long, so the weight's centre can move
           +-(0.095 - 0.035) = +-6.0 cm: the Moderate offset is the weight against the wall -->
      <geom name="weight" type="box" size="0.035 0.02 0.015" mass="0.5" contype="0" conaffinity="0" rgba="0.4 0.4 0.45 1"/>
    </body>
    <!-- the pusher: a 2 cm diameter cylinder (a capsule: MuJoCo's fast capsule-box collider), axis
         vertical, centred at the box's mid-height, 5 mm above the table; friction 0.2 against the box
         (steel on cardboard), its own by priority -->
    <body name="pusher" mocap="true" pos="0 -0.3 0.03">
      <geom name="pusher" type="capsule" size="0.01 0.015" friction="0.2 0.005 0.0001" priority="1" rgba="0.8 0.3 0.2 1"/>
    </body>
  </worldbody>
</mujoco>
