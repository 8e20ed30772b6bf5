<?xml version="1.0" encoding="UTF-8"?>
<!-- SROS2 access-control policy for the msbs graph on a rig (docs/bridge.md, "SROS2 / DDS
     Security"). Format: sros2 policy 0.2.0 with <enclaves> (Foxy and later, Jazzy).
     Generate the keystore and permissions on a full ROS 2 install with
       ros2 security generate_artifacts -k ~/msbs_keystore -p docs/sros2/msbs.policy.xml
     Not tested in this repository: the PyPI Fast DDS has no security plugins. Written from
     the topics and services the nodes create (bridge_node.py, estimator_node.py,
     controller_node.py, recorder_node.py, graph.py). Only /msbs/controller may publish the
     command topic; only /msbs/operator may call /plant/rearm. -->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/msbs/plant">
      <profiles>
        <profile ns="/" node="plant">
          <!-- every rclpy node: logging, parameters, diagnostics, start-up readiness -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/diagnostics</topic>
            <topic>/msbs/graph/readiness</topic>
            <!-- its values for the whole-loop check (docs/graph.md) -->
            <topic>/msbs/graph/loop_parameters</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/msbs/coil/current</topic>
            <topic>/msbs/ccd/position</topic>
            <topic>/msbs/plant/state</topic>
            <topic>/msbs/safety</topic>
            <topic>/clock</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/msbs/controller/command</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/estop</service>
            <service>~/rearm</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/msbs/disturbance_estimator">
      <profiles>
        <profile ns="/" node="disturbance_estimator">
          <!-- every rclpy node: logging, parameters, diagnostics, start-up readiness -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/diagnostics</topic>
            <topic>/msbs/graph/readiness</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <!-- the loop nodes' values, for the whole-loop check (docs/graph.md) -->
            <topic>/msbs/graph/loop_parameters</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/msbs/estimator/disturbance</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/msbs/ccd/position</topic>
            <topic>/msbs/coil/current</topic>
          </topics>
        </profile>
        <!-- disturbance_estimator's hidden input node (LoopNode.polled, real time): it only reads -->
        <profile ns="/" node="_disturbance_estimator_inputs">
          <topics publish="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/msbs/coil/current</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/msbs/controller">
      <profiles>
        <profile ns="/" node="controller">
          <!-- every rclpy node: logging, parameters, diagnostics, start-up readiness -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/diagnostics</topic>
            <topic>/msbs/graph/readiness</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
            <!-- the loop nodes' values, for the whole-loop check (docs/graph.md) -->
            <topic>/msbs/graph/loop_parameters</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
          <topics publish="ALLOW">
            <topic>/msbs/controller/command</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/msbs/ccd/position</topic>
            <topic>/msbs/coil/current</topic>
            <topic>/msbs/estimator/disturbance</topic>
            <topic>/msbs/safety</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/estop</service>
            <service>~/rearm</service>
          </services>
        </profile>
        <!-- controller's hidden input node (LoopNode.polled, real time): it only reads -->
        <profile ns="/" node="_controller_inputs">
          <topics publish="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/msbs/coil/current</topic>
            <topic>/msbs/estimator/disturbance</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/msbs/recorder">
      <profiles>
        <profile ns="/" node="recorder">
          <!-- every rclpy node: logging, parameters, diagnostics, start-up readiness -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/diagnostics</topic>
            <topic>/msbs/graph/readiness</topic>
          </topics>
          <topics publish="ALLOW" subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
        <!-- recorder's hidden input node (its Polled inputs): it only reads -->
        <profile ns="/" node="_recorder_inputs">
          <topics publish="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/msbs/coil/current</topic>
            <topic>/msbs/ccd/position</topic>
            <topic>/msbs/plant/state</topic>
            <topic>/msbs/estimator/disturbance</topic>
            <topic>/msbs/controller/command</topic>
            <topic>/msbs/safety</topic>
            <topic>/diagnostics</topic>
            <topic>/clock</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/msbs/operator">
      <profiles>
        <!-- the operator's tool: a node named operator (an rclpy client, as the tests use) -->
        <profile ns="/" node="operator">
          <topics subscribe="ALLOW">
            <topic>/diagnostics</topic>
            <topic>/msbs/safety</topic>
            <topic>/rosout</topic>
          </topics>
          <services request="ALLOW">
            <service>/plant/estop</service>
            <service>/plant/rearm</service>
            <service>/controller/estop</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
