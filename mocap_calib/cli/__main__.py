"""``python -m mocap_calib.cli``: the ``mocap-calib`` command."""

from mocap_calib.cli.app import run

run()
