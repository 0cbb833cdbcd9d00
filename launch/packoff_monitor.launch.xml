<!-- Both packoff_monitor nodes: ros2 launch packoff_monitor packoff_monitor.launch.xml
     The XML twin of packoff_monitor.launch.py, without its file overrides: the well,
     calibration and baseline files come from params_file (set them there). -->
<launch>
  <arg name="params_file" default="$(find-pkg-share packoff_monitor)/config/packoff_monitor.params.yaml"
       description="parameter file of both nodes"/>
  <arg name="namespace" default="" description="namespace of both nodes (e.g. well7); empty = the root"/>
  <arg name="use_sim_time" default="false" description="true: run on /clock (a bag replayed with --clock)"/>
  <group>
    <push-ros-namespace namespace="$(var namespace)"/>
    <node pkg="packoff_monitor" exec="observer" name="packoff_observer" output="screen">
      <param from="$(var params_file)"/>
      <param name="use_sim_time" value="$(var use_sim_time)"/>
    </node>
    <node pkg="packoff_monitor" exec="detector" name="packoff_detector" output="screen">
      <param from="$(var params_file)"/>
      <param name="use_sim_time" value="$(var use_sim_time)"/>
    </node>
  </group>
</launch>
