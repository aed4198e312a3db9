"""The ``mocap-calib`` command (``python -m mocap_calib.cli``): one module per group of verbs."""

from __future__ import annotations

from mocap_calib.cli.app import main

__all__ = ['main']
