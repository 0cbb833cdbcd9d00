<?xml version="1.0" encoding="UTF-8"?>
<!--
  SROS2 access-control policy of packoff_monitor (the sros2 policy format, version 0.2.0).

  Who may do what on the rig's DDS domain once security is enforced:
  * the observer subscribes to the rig inputs (and /clock for replays) and publishes the
    estimates and its health;
  * the detector subscribes to the estimates, publishes the alarm, location, magnitude and
    its health, and answers packoff/acknowledge and packoff/learn_baseline;
  * the operator console (rqt, ros2 topic echo, ros2 service call) reads the outputs and is
    the only one allowed to call the two services;
  * the rig's sensor gateway is the only one allowed to publish the rig inputs.
  Every node also gets what any rclpy node needs: /rosout, /parameter_events and its own
  parameter services (~/...).

  The topic names are relative (resolved in the profile's ns): for a monitor started in a
  namespace (__ns:=/well7, or the launch file's namespace:=well7) set ns="/well7" in each
  profile. rig/downhole/annulus_pressure_* covers any number of annulus sensors. Steps to
  generate the keystore and enable it: docs/deployment.md, "Security".
-->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/packoff_monitor/observer">
      <profiles>
        <profile ns="/" node="packoff_observer">
          <topics subscribe="ALLOW">
            <topic>rig/pump_pressure</topic>
            <topic>rig/choke_pressure</topic>
            <topic>rig/downhole/drillstring_pressure</topic>
            <topic>rig/downhole/annulus_pressure_*</topic>
            <topic>rig/pump_flow</topic>
            <topic>rig/backpressure_pump_flow</topic>
            <topic>rig/choke_flow</topic>
            <topic>rig/choke_opening</topic>
            <topic>rig/mpd/pressure_setpoint</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics publish="ALLOW">
            <topic>packoff/estimates</topic>
            <topic>/diagnostics</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/packoff_monitor/detector">
      <profiles>
        <profile ns="/" node="packoff_detector">
          <topics subscribe="ALLOW">
            <topic>packoff/estimates</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics publish="ALLOW">
            <topic>packoff/alarm</topic>
            <topic>packoff/location</topic>
            <topic>packoff/magnitude</topic>
            <topic>/diagnostics</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>packoff/acknowledge</service>
            <service>packoff/learn_baseline</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/packoff_monitor/operator">
      <profiles>
        <profile ns="/" node="packoff_operator">
          <topics subscribe="ALLOW">
            <topic>packoff/alarm</topic>
            <topic>packoff/location</topic>
            <topic>packoff/magnitude</topic>
            <topic>packoff/estimates</topic>
            <topic>/diagnostics</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services request="ALLOW">
            <service>packoff/acknowledge</service>
            <service>packoff/learn_baseline</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/packoff_monitor/rig_gateway">
      <profiles>
        <profile ns="/" node="rig_gateway">
          <topics publish="ALLOW">
            <topic>rig/pump_pressure</topic>
            <topic>rig/choke_pressure</topic>
            <topic>rig/downhole/drillstring_pressure</topic>
            <topic>rig/downhole/annulus_pressure_*</topic>
            <topic>rig/pump_flow</topic>
            <topic>rig/backpressure_pump_flow</topic>
            <topic>rig/choke_flow</topic>
            <topic>rig/choke_opening</topic>
            <topic>rig/mpd/pressure_setpoint</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
