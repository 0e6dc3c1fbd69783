<mujoco model="three-link-arm">
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="base">
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0.05" mass="0.5" diaginertia="0.002 0.002 0.001"/>
      <body name="upper" pos="0 0 0.1">
        <joint name="shoulder" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.03" mass="1.0"/>
        <body name="fore" pos="0.4 0 0">
          <joint name="elbow" type="hinge" axis="0 1 0"/>
          <geom type="capsule" fromto="0 0 0 0.35 0 0" size="0.025" mass="0.6"/>
          <site name="tip" pos="0.35 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
