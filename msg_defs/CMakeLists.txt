cmake_minimum_required(VERSION 3.16)
project(mocap_calib_msgs)

if(NOT CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 17)
endif()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/MarkerObservations.msg"
  "msg/MatchedMarker.msg"
  "msg/MatchedFrame.msg"
  "msg/ErrorStatistic.msg"
  "msg/CameraCalibration.msg"
  "msg/RigCalibration.msg"
  "msg/CalibrationStatus.msg"
  "msg/StreamProgress.msg"
  "srv/StartCalibration.srv"
  "srv/CancelCalibration.srv"
  DEPENDENCIES std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)

# Python-wheel builds only (scikit-build-core, see pyproject.toml): the ROS wheels
# export the include directories of the machine they were built on (for instance
# /opt/python/cp311-cp311/include/python3.11), and CMake refuses imported targets with
# include directories that do not exist. Drop those. Off in a colcon build on a normal
# Jazzy install, where every exported path exists; harmless there even when on.
if(DEFINED SKBUILD)
  set(_mocap_prune_default ON)
else()
  set(_mocap_prune_default OFF)
endif()
option(MOCAP_CALIB_PRUNE_MISSING_INCLUDES
  "Remove non-existent include directories from imported targets (wheel builds)"
  ${_mocap_prune_default})
if(MOCAP_CALIB_PRUNE_MISSING_INCLUDES)
  get_property(_mocap_targets DIRECTORY PROPERTY IMPORTED_TARGETS)
  foreach(_mocap_target IN LISTS _mocap_targets)
    get_target_property(_mocap_dirs ${_mocap_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _mocap_dirs)
      continue()
    endif()
    set(_mocap_kept "")
    foreach(_mocap_dir IN LISTS _mocap_dirs)
      if(_mocap_dir MATCHES "\\$<" OR EXISTS "${_mocap_dir}")
        list(APPEND _mocap_kept "${_mocap_dir}")
      else()
        message(STATUS "${_mocap_target}: dropping missing include dir ${_mocap_dir}")
      endif()
    endforeach()
    set_target_properties(${_mocap_target} PROPERTIES
      INTERFACE_INCLUDE_DIRECTORIES "${_mocap_kept}")
  endforeach()
endif()

ament_package()
