# redlink_msgs: interface package built with the ROS 2 Jazzy PyPI wheels
# (see shared/ros-wheels.md). Built by scripts/setup.sh with plain cmake:
#   cmake -S msgs/redlink_msgs -B build/redlink_msgs -DCMAKE_PREFIX_PATH=$VENV \
#         -DCMAKE_INSTALL_PREFIX=$VENV -DPython3_EXECUTABLE=$VENV/bin/python -DBUILD_TESTING=OFF
cmake_minimum_required(VERSION 3.21)
project(redlink_msgs)

# Needed before rosidl: the fix-up below replaces the wheels' stale include paths
# with this interpreter's (Python.h) and numpy's include directories.
find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)
# Actions: their goal/result services and feedback topic use action_msgs (and through it
# unique_identifier_msgs), both in the wheels.
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/CartesianTarget.msg"
  "msg/ResolverState.msg"
  "msg/ControllerState.msg"
  "msg/JointModes.msg"
  "msg/SegmentRequest.msg"
  "msg/SegmentReply.msg"
  "msg/SegmentMessage.msg"
  "srv/FailJoint.srv"
  "action/FollowCartesianPath.action"
  DEPENDENCIES std_msgs builtin_interfaces action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

# Trap of the PyPI wheels: their exported CMake targets carry include paths of the
# wheel build machine (/opt/python/cp311-cp311/...), which do not exist here, and
# CMake stops with "includes non-existent path". Replace them with the include
# directories of the interpreter we build for.
get_property(_redlink_imported DIRECTORY PROPERTY IMPORTED_TARGETS)
foreach(_tgt IN LISTS _redlink_imported)
  get_target_property(_incs ${_tgt} INTERFACE_INCLUDE_DIRECTORIES)
  if(_incs AND "${_incs}" MATCHES "/opt/python/")
    set_target_properties(${_tgt} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${Python3_INCLUDE_DIRS};${Python3_NumPy_INCLUDE_DIRS}")
  endif()
endforeach()
