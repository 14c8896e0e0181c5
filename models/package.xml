<?xml version="1.0"?>
<package format="2">
  <name>dmp_drake</name>
  <version>0.1.0</version>
  <description>Model files of dmp_drake: the passive compliant 2-DOF arm of Basa and Schneider.</description>
  <maintainer email="dmp-drake@example.invalid">dmp_drake developers</maintainer>
  <license>MIT</license>
</package>
