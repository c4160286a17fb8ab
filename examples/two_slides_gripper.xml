<mujoco model="two_slides">
  <worldbody>
    <body name="palm" pos="0 0 0">
      <geom name="palm" type="box" size="0.06 0.025 0.02" pos="0 0 -0.02"/>
      <body name="left" pos="-0.04 0 0.03">
        <joint name="left_slide" type="slide" axis="1 0 0" range="0 0.04"/>
        <geom type="box" size="0.005 0.01 0.03" pos="-0.005 0 0" friction="0.9"/>
        <site name="pad_left" type="box" size="0.0005 0.01 0.01" pos="0 0 0.02"/>
      </body>
      <body name="right" pos="0.04 0 0.03">
        <joint name="right_slide" type="slide" axis="-1 0 0" range="0 0.04"/>
        <geom type="box" size="0.005 0.01 0.03" pos="0.005 0 0" friction="0.9"/>
        <site name="pad_right" type="box" size="0.0005 0.01 0.01" pos="0 0 0.02"/>
      </body>
    </body>
  </worldbody>
  <equality><joint joint1="right_slide" joint2="left_slide" polycoef="0 1 0 0 0"/></equality>
  <actuator><position name="close" joint="left_slide" kp="100" ctrlrange="0 0.04" forcelimited="true" forcerange="-60 60"/></actuator>
</mujoco>
