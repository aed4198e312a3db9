"""Package-level contracts: layering of the core, package metadata, interface list."""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ROOT / 'mocap_calib' / 'core'
CORE_THIRD_PARTY = frozenset({'numpy', 'scipy', 'cv2', 'numba'})


def forbidden_imports(source: str, module: str) -> list[tuple[int, str]]:
    """Imports of ``source`` (module ``module``, inside mocap_calib.core) that break layering.

    Allowed: the standard library, numpy, scipy, cv2, numba (the detector's compiled
    kernels) and mocap_calib.core itself
    (absolute or relative). Imports under ``if TYPE_CHECKING:`` count too.

    Returns:
        (line, imported module) for every forbidden import, in source order.
    """
    package = module.split('.')[:-1]  # the package a relative import starts from
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                names = ['.'.join([*base, *([node.module] if node.module else [])])]
            else:
                names = [node.module or '']
        for name in names:
            if not _allowed_in_core(name):
                found.append((node.lineno, name))
    return sorted(found)


def _allowed_in_core(name: str) -> bool:
    top = name.split('.')[0]
    if top == 'mocap_calib':
        return name == 'mocap_calib.core' or name.startswith('mocap_calib.core.')
    return top in CORE_THIRD_PARTY or top in sys.stdlib_module_names


def _core_files() -> list[Path]:
    return sorted(CORE.rglob('*.py'))


def test_forbidden_imports_negative_control() -> None:
    source = (
        'import os\nimport numpy as np\nfrom scipy import optimize\nimport cv2\n'
        'from . import camera\nfrom .dlt import dlt\nfrom mocap_calib.core import errors\n'
        'import rclpy\nfrom mocap_calib.io import bags\nfrom .. import cli\n'
        'from sensor_msgs.msg import Image\nimport yaml\n'
    )
    assert forbidden_imports(source, 'mocap_calib.core.x') == [
        (8, 'rclpy'),
        (9, 'mocap_calib.io'),
        (10, 'mocap_calib'),
        (11, 'sensor_msgs.msg'),
        (12, 'yaml'),
    ]


@pytest.mark.skipif(not CORE.is_dir(), reason='mocap_calib/core does not exist yet')
def test_core_imports_only_numpy_scipy_cv2_stdlib() -> None:
    problems = []
    for path in _core_files():
        rel = path.relative_to(ROOT)
        module = '.'.join(rel.with_suffix('').parts)
        for line, name in forbidden_imports(path.read_text(encoding='utf-8'), module):
            problems.append(f'{rel}:{line}: imports {name!r}')
    assert not problems, (
        'mocap_calib/core may import only numpy, scipy, cv2, numba, the standard library and '
        'mocap_calib.core:\n' + '\n'.join(problems)
    )


IO = ROOT / 'mocap_calib' / 'io'
IO_FORBIDDEN = ('mocap_calib.ros', 'mocap_calib.cli', 'mocap_calib.lab', 'rclpy')
PRODUCT_FORBIDDEN = ('mocap_calib.lab', 'mocap_calib.cli')


def imported_modules(source: str, module: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source`` (module ``module``).

    Relative imports are resolved against ``module``'s package; imports under
    ``if TYPE_CHECKING:`` and inside functions count too.
    """
    package = module.split('.')[:-1]
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                found.append(
                    (node.lineno, '.'.join([*base, *([node.module] if node.module else [])]))
                )
            else:
                found.append((node.lineno, node.module or ''))
    return sorted(found)


def _under(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + '.') for p in prefixes)


def _module_of(path: Path) -> str:
    return '.'.join(path.relative_to(ROOT).with_suffix('').parts)


def layering_problems(
    files: list[Path], forbidden: tuple[str, ...], sources: dict[Path, str] | None = None
) -> list[str]:
    """``file:line: imports 'name'`` for every import of a ``forbidden`` module (or below)."""
    problems = []
    for path in files:
        source = (sources or {}).get(path) or path.read_text(encoding='utf-8')
        for line, name in imported_modules(source, _module_of(path)):
            if _under(name, forbidden):
                problems.append(f'{path.relative_to(ROOT)}:{line}: imports {name!r}')
    return problems


def test_io_layering_negative_control() -> None:
    fake = IO / 'fake.py'
    source = (
        'import os\nfrom mocap_calib.core.errors import BagError\nimport rclpy.node\n'
        'from mocap_calib.ros import conversions\nfrom ..lab import simulate\n'
        'def f():\n    from mocap_calib.cli import main\n'
    )
    assert layering_problems([fake], IO_FORBIDDEN, {fake: source}) == [
        "mocap_calib/io/fake.py:3: imports 'rclpy.node'",
        "mocap_calib/io/fake.py:4: imports 'mocap_calib.ros'",
        "mocap_calib/io/fake.py:5: imports 'mocap_calib.lab'",
        "mocap_calib/io/fake.py:7: imports 'mocap_calib.cli'",
    ]


def test_io_imports_no_ros_cli_or_lab() -> None:
    """io reads and writes files and bags without ROS (rosbags, not rclpy)."""
    problems = layering_problems(sorted(IO.rglob('*.py')), IO_FORBIDDEN)
    assert not problems, 'mocap_calib/io must not import ROS, cli or lab:\n' + '\n'.join(problems)


def test_product_does_not_import_lab() -> None:
    """core, io and ros run without the simulator, renderer, statistics or experiments."""
    files = [
        p for d in ('core', 'io', 'ros') for p in sorted((ROOT / 'mocap_calib' / d).rglob('*.py'))
    ]
    problems = layering_problems(files, PRODUCT_FORBIDDEN)
    assert not problems, 'the product must not import mocap_calib.lab or cli:\n' + '\n'.join(
        problems
    )


CORE_LAYERS: tuple[tuple[str, ...], ...] = (
    ('errors',),
    ('checks', 'compiled', 'error_stats', 'order_stats', 'states', 'units'),
    ('geometry',),
    ('observations', 'static_object'),
    ('samples', 'image_size'),
    ('detection', 'matching', 'refine', 'history', 'monitoring'),
    ('metrics',),
    ('inliers', 'stability'),
    ('static', 'gates', 'validation', 'advice', 'rematch'),
    ('pipeline', 'wand'),
    ('session_types', 'takes', 'stall', 'session_collect'),
    ('session',),
)
"""The rooms of mocap_calib.core along the data path, lowest first: a module imports only
from its own room or from rooms of a lower layer (so no cycle between rooms)."""


def _core_unit(module: str) -> str | None:
    parts = module.split('.')
    return parts[2] if len(parts) > 2 and parts[:2] == ['mocap_calib', 'core'] else None


def upward_imports(source: str, module: str) -> list[str]:
    """Imports of ``source`` (a core module) from its own layer's other rooms or above."""
    rank = {unit: i for i, layer in enumerate(CORE_LAYERS) for unit in layer}
    own = _core_unit(module)
    if own is None or own not in rank:
        return [f'{module}: in no layer of CORE_LAYERS']
    bad = []
    for line, name in imported_modules(source, module):
        unit = _core_unit(name)
        if unit is None or unit == own:
            continue
        if unit not in rank or rank[unit] >= rank[own]:
            bad.append(f'{line}: {name}')
    return bad


def test_core_layers_negative_control() -> None:
    source = (
        'from mocap_calib.core.errors import ConfigError\n'
        'from mocap_calib.core.geometry.camera import Rig\n'
        'from mocap_calib.core.refine.cost import residuals\n'
        'from mocap_calib.core.matching.config import MatcherConfig\n'
        'from .dlt import dlt_resection\nfrom ..pipeline import calibrate_offline\n'
    )
    assert upward_imports(source, 'mocap_calib.core.geometry.camera') == [
        '3: mocap_calib.core.refine.cost',
        '4: mocap_calib.core.matching.config',
        '6: mocap_calib.core.pipeline',
    ]
    # from the top everything is downward, but .dlt resolves to a room that does not exist
    assert upward_imports(source, 'mocap_calib.core.session') == ['5: mocap_calib.core.dlt']
    assert upward_imports('', 'mocap_calib.core.newroom') == [
        'mocap_calib.core.newroom: in no layer of CORE_LAYERS'
    ]


def test_core_rooms_import_only_downward() -> None:
    problems = []
    for path in _core_files():
        module = _module_of(path)
        if module in ('mocap_calib.core.__init__',):
            continue
        for bad in upward_imports(path.read_text(encoding='utf-8'), module):
            problems.append(f'{path.relative_to(ROOT)}: {bad}')
    assert not problems, 'core rooms import only from lower layers (CORE_LAYERS):\n' + '\n'.join(
        problems
    )


def test_every_init_declares_all() -> None:
    missing = []
    for path in sorted((ROOT / 'mocap_calib').rglob('__init__.py')):
        tree = ast.parse(path.read_text(encoding='utf-8'))
        targets = [
            t.id
            for node in tree.body
            if isinstance(node, ast.Assign | ast.AnnAssign)
            for t in (node.targets if isinstance(node, ast.Assign) else [node.target])
            if isinstance(t, ast.Name)
        ]
        if '__all__' not in targets:
            missing.append(str(path.relative_to(ROOT)))
    assert not missing, f'__init__.py without __all__: {missing}'


SUBPACKAGES = (
    'core.geometry', 'core.detection', 'core.matching', 'core.static', 'core.refine',
    'core.wand', 'io.bags',
)  # fmt: skip


@pytest.mark.parametrize('package', SUBPACKAGES)
def test_a_subpackage_exports_every_module_s_public_names(package: str) -> None:
    """``from mocap_calib.core.refine import refine`` works for every name a module of the
    package lists in its ``__all__`` (a module added later is covered too)."""
    import importlib

    pkg = importlib.import_module(f'mocap_calib.{package}')
    folder = ROOT / 'mocap_calib' / package.replace('.', '/')
    missing = []
    for path in sorted(folder.glob('*.py')):
        if path.name == '__init__.py':
            continue
        module = importlib.import_module(f'mocap_calib.{package}.{path.stem}')
        assert hasattr(module, '__all__'), f'{path.relative_to(ROOT)} has no __all__'
        missing += [f'{path.stem}.{n}' for n in module.__all__ if n not in pkg.__all__]
        wrong = [n for n in module.__all__ if getattr(pkg, n) is not getattr(module, n)]
        assert not wrong, f'mocap_calib.{package}: {wrong} are not those of {path.stem}'
    assert not missing, f'mocap_calib.{package}.__all__ lacks {missing}'
    assert len(pkg.__all__) == len(set(pkg.__all__)), f'{package}: a name twice in __all__'


def _package_xml(path: Path) -> ET.Element:
    root = ET.parse(path).getroot()
    assert root.tag == 'package' and root.get('format') == '3', f'{path}: not format 3'
    return root


def test_versions_agree() -> None:
    import mocap_calib

    pyproject = (ROOT / 'msg_defs' / 'pyproject.toml').read_text(encoding='utf-8')
    match = re.search(r"^version = '([^']+)'", pyproject, re.MULTILINE)
    assert match, 'msg_defs/pyproject.toml has no version'
    versions = {
        'mocap_calib.__version__': mocap_calib.__version__,
        'package.xml': _package_xml(ROOT / 'package.xml').findtext('version'),
        'msg_defs/package.xml': _package_xml(ROOT / 'msg_defs' / 'package.xml').findtext(
            'version'
        ),
        'msg_defs/pyproject.toml': match.group(1),
    }
    assert len(set(versions.values())) == 1, f'versions differ: {versions}'


#: rosdep keys of the Python libraries imported under another name.
_PYTHON_KEYS = {
    'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'cv2': 'python3-opencv',
    'yaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib', 'pytest': 'python3-pytest',
    'mpl_toolkits': 'python3-matplotlib',  # mplot3d ships with matplotlib
    'hypothesis': 'python3-hypothesis',
}  # fmt: skip
#: Without a rosdep key: pip-installed (package.xml says so), pinned in runtime.txt.
_PIP_ONLY = {'rosbags': 'rosbags', 'mcap': 'mcap', 'tomli_w': 'tomli-w', 'numba': 'numba'}


def third_party_imports(source: str) -> set[str]:
    """Top-level modules ``source`` imports, less the standard library and mocap_calib."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name.split('.')[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            found.add(node.module.split('.')[0])
    return {m for m in found if m not in sys.stdlib_module_names and m != 'mocap_calib'}


def _imports_under(*folders: str) -> dict[str, str]:
    """{module: first file importing it} over the .py files of ``folders``."""
    first: dict[str, str] = {}
    for folder in folders:
        for path in sorted((ROOT / folder).rglob('*.py')):
            for module in third_party_imports(path.read_text(encoding='utf-8')):
                first.setdefault(module, str(path.relative_to(ROOT)))
    return first


def test_third_party_imports_negative_control() -> None:
    source = (
        'import os\nimport numpy.linalg\nfrom launch_ros.actions import Node\n'
        'from . import x\nfrom mocap_calib.core import camera\n'
    )
    assert third_party_imports(source) == {'numpy', 'launch_ros'}


def test_package_xml_declares_every_imported_dependency() -> None:
    """What the package and its launch file import is an exec_depend; what the tests
    import (and the pytest-timeout plugin setup.cfg uses) is an exec_ or test_depend."""
    root = _package_xml(ROOT / 'package.xml')
    assert root.findtext('name') == 'mocap_calib'
    assert root.findtext('export/build_type') == 'ament_python'
    run = {e.text for e in root if e.tag in ('depend', 'exec_depend')}
    test = run | {e.text for e in root if e.tag == 'test_depend'}
    pinned = (ROOT / 'requirements' / 'runtime.txt').read_text(encoding='utf-8')

    def missing(imports: dict[str, str], declared: set[str | None]) -> list[str]:
        out = []
        for module, where in sorted(imports.items()):
            if module in _PIP_ONLY:
                if f'{_PIP_ONLY[module]}==' not in pinned:
                    out.append(f'{module} ({where}): not pinned in requirements/runtime.txt')
            elif _PYTHON_KEYS.get(module, module) not in declared:
                out.append(f'{_PYTHON_KEYS.get(module, module)} ({where})')
        return out

    gaps = missing(_imports_under('mocap_calib', 'launch'), run)
    assert not gaps, f'package.xml lacks exec_depend: {gaps}'
    used = _imports_under('test')
    if re.search(r'^timeout\s*=', (ROOT / 'setup.cfg').read_text(encoding='utf-8'), re.M):
        used['python3-pytest-timeout'] = 'setup.cfg'
    gaps = missing({m: w for m, w in used.items() if m != 'conftest'}, test)
    assert not gaps, f'package.xml lacks test_depend: {gaps}'


def test_interface_package_lists_every_definition() -> None:
    cmake = (ROOT / 'msg_defs' / 'CMakeLists.txt').read_text(encoding='utf-8')
    listed = set(re.findall(r'"((?:msg|srv|action)/\w+\.(?:msg|srv|action))"', cmake))
    on_disk = {
        str(p.relative_to(ROOT / 'msg_defs'))
        for kind in ('msg', 'srv', 'action')
        for p in (ROOT / 'msg_defs' / kind).glob(f'*.{kind}')
    }
    assert listed == on_disk, (
        f'msg_defs/CMakeLists.txt: not listed {sorted(on_disk - listed)}, '
        f'missing files {sorted(listed - on_disk)}'
    )
    root = _package_xml(ROOT / 'msg_defs' / 'package.xml')
    assert root.findtext('member_of_group') == 'rosidl_interface_packages'
    assert (ROOT / 'msg_defs' / 'tf2_msgs_venv' / 'COLCON_IGNORE').is_file()


def test_console_script_entry_point() -> None:
    setup_py = (ROOT / 'setup.py').read_text(encoding='utf-8')
    assert "'mocap-calib = mocap_calib.cli:run'" in setup_py
    from mocap_calib import cli

    assert callable(cli.run)


def test_fast_dds_profile_loads_without_errors() -> None:
    """config/fastdds.xml parses: Fast DDS ignores a bad profile file and only logs it.

    A participant is created in a subprocess with the profile as the default profile file;
    any XMLPARSER error in its output (Fast DDS logs to stdout) fails the test.
    """
    pytest.importorskip('rclpy')
    import os
    import subprocess

    profile = ROOT / 'config' / 'fastdds.xml'
    env = dict(os.environ)
    env.update(
        FASTRTPS_DEFAULT_PROFILES_FILE=str(profile),
        FASTDDS_DEFAULT_PROFILES_FILE=str(profile),
        RMW_IMPLEMENTATION='rmw_fastrtps_cpp',
        ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
    )
    code = (
        'import rclpy\n'
        'rclpy.init()\n'
        "node = rclpy.create_node('test_fastdds_profile')\n"
        'node.destroy_node()\n'
        'rclpy.shutdown()\n'
    )
    result = subprocess.run(
        [sys.executable, '-c', code], env=env, capture_output=True, text=True, timeout=60
    )
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    assert 'XMLPARSER' not in output, f'{profile} does not parse:\n{output}'


def test_architecture_names_modules_that_exist() -> None:
    """Every module path ARCHITECTURE.md names (``core/x.py``, ``io/bags/``) exists."""
    text = (ROOT / 'ARCHITECTURE.md').read_text(encoding='utf-8')
    paths = set(re.findall(r'`((?:core|io|ros|cli|lab)/[\w/]*(?:\.py)?)`', text))
    assert len(paths) > 30
    missing = sorted(p for p in paths if not (ROOT / 'mocap_calib' / p).exists())
    assert not missing, f'ARCHITECTURE.md names modules that do not exist: {missing}'
