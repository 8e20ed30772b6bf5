cmake_minimum_required(VERSION 3.8)
project(msbs_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PlantState.msg"
  "msg/PositionMeasurement.msg"
  "msg/CoilCurrent.msg"
  "msg/DisturbanceEstimate.msg"
  "msg/CoilCommand.msg"
  "msg/SafetyState.msg"
  # A composed loop process's batched feed of its loop topics (msbs_graph.trace).
  "msg/LoopTrace.msg"
  # The 6-DOF graph's (docs/model-6dof.md, "Graph messages").
  "msg/PoseMeasurement.msg"
  "msg/CoilCurrents.msg"
  "msg/CoilCommands.msg"
  "msg/WrenchEstimate.msg"
  "msg/SixDofPlantState.msg"
  DEPENDENCIES std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
