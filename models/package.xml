<?xml version="1.0"?>
<!-- Makes package://drake_us/... resolve to this folder (models/). -->
<package format="2">
  <name>drake_us</name>
  <version>0.1.0</version>
  <description>Robot, probe and scene models of drake-us.</description>
  <maintainer email="drake-us@users.noreply.github.com">drake-us developers</maintainer>
  <license>BSD-3-Clause</license>
</package>
