<?xml version="1.0" encoding="UTF-8"?>
<!--
  SROS2 access-control policy of the panel_flutter_ros suite (namespace /panel).

  One enclave per process (plant_controller: the plant and the controller in one process, both
  profiles in one enclave); each node may publish and subscribe only what its role needs. In particular
  only the controller enclave may publish piezo_command, only the plant may publish state and
  dynamic_pressure, and only the operator enclave may call the plant's reset/impulse and the
  controller's enable service from outside (the operator enclave is for the test conductor's
  ros2 CLI tools: read everything, call the services that change the run; no comments inside
  <enclaves>: sros2 reads every child there as an enclave). With DDS-Security enabled these rules are enforced
  by the middleware with signed permissions; without it (the PyPI Fast DDS here has no security
  libraries) the nodes still check publishers themselves (docs/safety.md).

  Generate artifacts:   ros2 security create_keystore keystore
                        ros2 security generate_artifacts -k keystore -p config/sros2/policy.xml
  Run with security:    ROS_SECURITY_KEYSTORE=$PWD/keystore ROS_SECURITY_ENABLE=true \
                        ROS_SECURITY_STRATEGY=Enforce ros2 launch panel_flutter_ros flutter_suite.launch.py
  (the launch file gives each process its enclave: ros-args enclave /panel_flutter_ros/EXECUTABLE).
  The launch file remaps /clock to the suite's own clock (/panel/clock): both are allowed.
  Another namespace (e.g. /wing2): copy this file and replace ns="/panel" and /panel/.
-->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/panel_flutter_ros/plant">
      <profiles>
        <profile ns="/panel" node="plant">
          <topics publish="ALLOW">
            <topic>clock</topic>
            <topic>applied_command</topic>
            <topic>sensors</topic>
            <topic>sensors/layout</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>state</topic>
            <topic>dynamic_pressure</topic>
            <topic>lambda</topic>
            <topic>/clock</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
            <topic>~/reset/_service_event</topic>
            <topic>~/impulse/_service_event</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>clock</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>piezo_command</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
            <topic>~/reset/_service_event</topic>
            <topic>~/impulse/_service_event</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
            <service>~/reset</service>
            <service>~/impulse</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/panel_flutter_ros/controller">
      <profiles>
        <profile ns="/panel" node="controller">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>piezo_command</topic>
            <topic>controller/design</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
            <topic>~/enable/_service_event</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>clock</topic>
            <topic>sensors</topic>
            <topic>sensors/layout</topic>
            <topic>dynamic_pressure</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>state</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
            <topic>~/enable/_service_event</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
            <service>~/enable</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/panel_flutter_ros/plant_controller">
      <profiles>
        <profile ns="/panel" node="plant">
          <topics publish="ALLOW">
            <topic>clock</topic>
            <topic>applied_command</topic>
            <topic>sensors</topic>
            <topic>sensors/layout</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>state</topic>
            <topic>dynamic_pressure</topic>
            <topic>lambda</topic>
            <topic>/clock</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
            <topic>~/reset/_service_event</topic>
            <topic>~/impulse/_service_event</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>clock</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>piezo_command</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
            <topic>~/reset/_service_event</topic>
            <topic>~/impulse/_service_event</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
            <service>~/reset</service>
            <service>~/impulse</service>
          </services>
        </profile>
        <profile ns="/panel" node="controller">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>piezo_command</topic>
            <topic>controller/design</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
            <topic>~/enable/_service_event</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>clock</topic>
            <topic>sensors</topic>
            <topic>sensors/layout</topic>
            <topic>dynamic_pressure</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>state</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
            <topic>~/enable/_service_event</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
            <service>~/enable</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/panel_flutter_ros/monitor">
      <profiles>
        <profile ns="/panel" node="monitor">
          <topics publish="ALLOW">
            <topic>monitor/angle_sensors</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>monitor/angle</topic>
            <topic>monitor/angle_model</topic>
            <topic>monitor/angle_data</topic>
            <topic>monitor/warning</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>clock</topic>
            <topic>applied_command</topic>
            <topic>sensors</topic>
            <topic>sensors/layout</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>state</topic>
            <topic>dynamic_pressure</topic>
            <topic>controller/design</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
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
    <enclave path="/panel_flutter_ros/recorder">
      <profiles>
        <profile ns="/panel" node="recorder">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
            <topic>/diagnostics</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>clock</topic>
            <topic>applied_command</topic>
            <topic>sensors</topic>
            <topic>sensors/layout</topic>
            <topic>monitor/angle_sensors</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
            <topic>state</topic>
            <topic>dynamic_pressure</topic>
            <topic>lambda</topic>
            <topic>piezo_command</topic>
            <topic>controller/design</topic>
            <topic>monitor/angle</topic>
            <topic>monitor/angle_model</topic>
            <topic>monitor/angle_data</topic>
            <topic>monitor/warning</topic>
            <topic>/diagnostics</topic>
            <topic>~/set_parameters/_service_event</topic>
            <topic>~/set_parameters_atomically/_service_event</topic>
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
    <enclave path="/panel_flutter_ros/operator">
      <profiles>
        <profile ns="/" node="operator">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/panel/clock</topic>
            <topic>/panel/applied_command</topic>
            <topic>/panel/sensors</topic>
            <topic>/panel/sensors/layout</topic>
            <topic>/panel/monitor/angle_sensors</topic>
            <topic>/panel/state</topic>
            <topic>/panel/dynamic_pressure</topic>
            <topic>/panel/lambda</topic>
            <topic>/panel/controller/design</topic>
            <topic>/panel/monitor/angle</topic>
            <topic>/panel/monitor/angle_model</topic>
            <topic>/panel/monitor/angle_data</topic>
            <topic>/panel/monitor/warning</topic>
            <topic>/diagnostics</topic>
            <topic>/clock</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services request="ALLOW">
            <service>/panel/plant/reset</service>
            <service>/panel/plant/impulse</service>
            <service>/panel/controller/enable</service>
            <service>/panel/*/describe_parameters</service>
            <service>/panel/*/get_parameter_types</service>
            <service>/panel/*/get_parameters</service>
            <service>/panel/*/list_parameters</service>
            <service>/panel/*/set_parameters</service>
            <service>/panel/*/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
