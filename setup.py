"""ament_python package mocap_calib (colcon on a ROS 2 Jazzy install, or pip in .venv)."""

from __future__ import annotations

from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = 'mocap_calib'
HERE = Path(__file__).resolve().parent


def _version() -> str:
    """The version in mocap_calib/__init__.py (one place to bump it, besides package.xml)."""
    for line in (HERE / PACKAGE / '__init__.py').read_text(encoding='utf-8').splitlines():
        if line.startswith('__version__'):
            return line.split('=', 1)[1].strip().strip('\'"')
    raise RuntimeError(f'no __version__ in {PACKAGE}/__init__.py')


def _tree(folder: str) -> list[tuple[str, list[str]]]:
    """data_files entries installing folder/ (recursively) into share/<package>/folder/."""
    entries = []
    for path in sorted((HERE / folder).rglob('*')):
        if path.is_file() and '__pycache__' not in path.parts:
            rel = path.relative_to(HERE)
            entries.append((f'share/{PACKAGE}/{rel.parent.as_posix()}', [rel.as_posix()]))
    return entries


data_files = [
    ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
    (f'share/{PACKAGE}', ['package.xml']),
    *_tree('config'),
    *_tree('launch'),
]

setup(
    name=PACKAGE,
    version=_version(),
    packages=find_packages(include=[PACKAGE, f'{PACKAGE}.*']),
    data_files=data_files,
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='mocap_calib maintainers',
    maintainer_email='maintainers@mocap-calib.invalid',
    description='Multi-camera motion-capture rig calibration (ROS 2 Jazzy nodes and offline)',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={
        'console_scripts': [
            'mocap-calib = mocap_calib.cli:run',
            'calibrator_node = mocap_calib.ros.calibrator_node:main',
            'detector_node = mocap_calib.ros.detector_node:main',
            'matcher_node = mocap_calib.ros.matcher_node:main',
            'visualizer_node = mocap_calib.ros.visualizer_node:main',
        ],
    },
)
