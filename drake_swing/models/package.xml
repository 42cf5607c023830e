<?xml version="1.0"?>
<package format="2">
  <name>drake_swing</name>
  <version>0.1.0</version>
  <description>Models of the drake-swing loading station: UR5 with gripper and cylinder, conveyor trolley.</description>
  <maintainer email="drake-swing@example.invalid">drake-swing developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
