"""mocap_calib: calibration of multi-camera motion-capture rigs (ROS 2 Jazzy).

Layers (see ARCHITECTURE.md): ``mocap_calib.core`` is pure numpy/scipy/cv2,
``mocap_calib.io`` reads and writes files and bags, ``mocap_calib.ros`` holds the rclpy
nodes, and ``mocap_calib.cli`` the ``mocap-calib`` command. Importing this package
imports none of them.

Importing it sets one BLAS / OpenMP thread (:data:`BLAS_THREAD_VARS`) for a process
whose numpy is not loaded yet, unless the caller set them: every entry point
(``mocap-calib``, ``ros2 run mocap_calib ...``, ``python -m mocap_calib.cli``) imports
this package before numpy, so a colcon install or ``ros2 launch`` gets what ``./run``
sets. The small dense solves of a calibration gain nothing from BLAS threads, and on a
busy machine their spinning pools cost 3.8-5.6x the refinement's CPU (README, platform
notes; ``bench/bench_blas_threads.py``). One thread also makes the sums' order, and so
the results, the same on every machine.
"""

from __future__ import annotations

import os

__all__ = ['__version__', 'BLAS_THREAD_VARS']

__version__ = '0.1.0'

#: The thread counts of OpenBLAS, OpenMP and MKL, read once when numpy loads its BLAS.
BLAS_THREAD_VARS = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')

for _var in BLAS_THREAD_VARS:
    os.environ.setdefault(_var, '1')  # the caller's own setting stands
del _var
