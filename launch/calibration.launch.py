"""Launch the calibration nodes (full ROS 2 Jazzy install with launch / launch_ros).

    ros2 launch mocap_calib calibration.launch.py
    ros2 launch mocap_calib calibration.launch.py params_file:=/path/to/ring8.yaml \\
        cameras:='[cam0, cam1, cam2, cam3, cam4, cam5, cam6, cam7]' use_detector:=true

Starts calibrator_node, matcher_node, visualizer_node (use_visualizer) and detector_node
(use_detector: only for image streams; cameras that centroid on board publish
/mocap/<cam>/markers themselves), each with the same ``ros__parameters`` file (``/**:``
and per-node sections) and, when ``cameras`` is given, that camera list on top of it.
``mocap-calib live`` starts the same set where launch is not installed (the venv).

Multi-machine: this is plain DDS. Run a detector per camera computer
(``ros2 run mocap_calib detector_node --ros-args -p cameras:='[cam2]'``) and this launch
file on the calibration computer, all with the same ROS_DOMAIN_ID.
"""

from __future__ import annotations

try:
    import yaml
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction
    from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
    from launch_ros.actions import Node
    from launch_ros.substitutions import FindPackageShare
except ImportError:  # a venv without launch: the file still compiles (test suite)
    LaunchDescription = None

PACKAGE = 'mocap_calib'


def _nodes(context, *args, **kwargs):  # type: ignore[no-untyped-def]
    params = [LaunchConfiguration('params_file').perform(context)]
    cameras_text = LaunchConfiguration('cameras').perform(context).strip()
    if cameras_text:
        cameras = yaml.safe_load(cameras_text)
        names_ok = isinstance(cameras, list) and all(isinstance(c, str) for c in cameras)
        if not (names_ok and cameras):
            raise ValueError(
                f"cameras must be a list of names like '[cam0, cam1]', got {cameras_text!r}"
            )
        params.append({'cameras': cameras})
    truthy = ('true', '1', 'yes', 'on')
    executables = ['calibrator_node', 'matcher_node']
    if LaunchConfiguration('use_detector').perform(context).lower() in truthy:
        executables.append('detector_node')
    if LaunchConfiguration('use_visualizer').perform(context).lower() in truthy:
        executables.append('visualizer_node')
    return [
        Node(
            package=PACKAGE,
            executable=exe,
            name=exe[: -len('_node')],
            output='screen',
            emulate_tty=True,
            parameters=params,
        )
        for exe in executables
    ]


def generate_launch_description():  # type: ignore[no-untyped-def]
    if LaunchDescription is None:
        raise RuntimeError(
            'calibration.launch.py needs launch and launch_ros (a full ROS 2 Jazzy install); '
            'in the venv run: mocap-calib live --params config/paper4.yaml'
        )
    default_params = PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', 'paper4.yaml'])
    return LaunchDescription(
        [
            DeclareLaunchArgument(
                'params_file',
                default_value=default_params,
                description='ros__parameters YAML for every node',
            ),
            DeclareLaunchArgument(
                'cameras',
                default_value='',
                description="camera list overriding the file's, e.g. "
                "'[cam0, cam1, cam2, cam3]' ('' = the file's)",
            ),
            DeclareLaunchArgument(
                'use_detector',
                default_value='false',
                description='start detector_node (image streams)',
            ),
            DeclareLaunchArgument(
                'use_visualizer',
                default_value='true',
                description='start visualizer_node (RViz markers, /diagnostics)',
            ),
            OpaqueFunction(function=_nodes),
        ]
    )
