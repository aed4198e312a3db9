"""mocap_calib: calibration of multi-camera motion-capture rigs (ROS 2 Jazzy).

Layers (see ARCHITECTURE.md): ``mocap_calib.core`` is pure numpy/scipy/cv2,
``mocap_calib.io`` reads and writes files and bags, ``mocap_calib.ros`` holds the rclpy
nodes, and ``mocap_calib.cli`` the ``mocap-calib`` command. Importing this package
imports none of them.
"""

from __future__ import annotations

__all__ = ['__version__']

__version__ = '0.1.0'
