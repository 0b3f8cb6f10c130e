"""Every package declares what its code imports (so rosdep installs it) and ships only what it
has: each import of a package's sources that is not the standard library nor the package
itself is an ``exec_depend`` of its package.xml; each data glob of its setup.py matches files."""

import ast
import glob
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = sorted(p.parent.name for p in (ROOT / 'src').glob('*/package.xml'))
#: Python import name -> rosdep key (ROS packages are their own keys).
ROSDEP_KEYS = {
    'numpy': 'python3-numpy', 'yaml': 'python3-yaml', 'matplotlib': 'python3-matplotlib',
    'scipy': 'python3-scipy', 'mcap': 'python3-mcap', 'mcap_ros2': 'python3-mcap-ros2-support',
    'pyarrow': 'python3-pyarrow', 'tqdm': 'python3-tqdm', 'cma': 'python3-cma',
    'distributed': 'python3-distributed', 'dask': 'python3-dask', 'zstandard': 'python3-zstandard',
    'lz4': 'python3-lz4', 'rosbags': 'python3-rosbags', 'control': 'python3-control',
    'foxglove': 'python3-foxglove-sdk-pip',
}
ROS = {'rclpy', 'std_msgs', 'geometry_msgs', 'diagnostic_msgs', 'rosgraph_msgs',
       'rcl_interfaces', 'builtin_interfaces', 'rosidl_runtime_py', 'rpyutils',
       'ament_index_python'}


def imports_of(package: str) -> set[str]:
    """Top-level names the package's own modules import (tests excluded)."""
    names: set[str] = set()
    for path in (ROOT / 'src' / package / package).rglob('*.py'):
        tree = ast.parse(path.read_text(encoding='utf-8'))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names.update(alias.name.split('.')[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split('.')[0])
    return names - set(sys.stdlib_module_names) - {package, '__future__'}


def declared(package: str) -> set[str]:
    text = (ROOT / 'src' / package / 'package.xml').read_text(encoding='utf-8')
    return set(re.findall(r'<(?:exec_)?depend>([^<]+)</(?:exec_)?depend>', text))


@pytest.mark.parametrize('package', PACKAGES)
def test_every_package_xml_is_well_formed_and_an_ament_python_package(package):
    """A comment holding a double hyphen made acc_bringup's package.xml malformed XML; colcon
    then took it for a plain Python package, set up no ament prefix for it, and ``ros2 run
    acc_bringup ...`` found no such package (the clean-clone CI's layout tests)."""
    import xml.etree.ElementTree as ET
    root = ET.parse(ROOT / 'src' / package / 'package.xml').getroot()
    assert root.findtext('name') == package
    assert root.findtext('export/build_type') == 'ament_python'


@pytest.mark.parametrize('package', PACKAGES)
def test_every_import_of_a_package_is_declared_in_its_package_xml(package):
    missing = []
    for name in sorted(imports_of(package)):
        key = name if name in PACKAGES or name in ROS else ROSDEP_KEYS.get(name)
        assert key is not None, f'{package} imports {name}: add its rosdep key to ROSDEP_KEYS'
        if key not in declared(package):
            missing.append(key)
    assert not missing, f'{package}/package.xml lacks <exec_depend> {missing}'


@pytest.mark.parametrize('package', PACKAGES)
def test_every_data_glob_of_setup_py_matches_files_of_the_package(package):
    source = (ROOT / 'src' / package / 'setup.py').read_text(encoding='utf-8')
    patterns = re.findall(r"glob\((package_name \+ )?'([^']+)'\)", source)
    for inside, pattern in patterns:
        base = ROOT / 'src' / package / (package if inside else '')
        assert glob.glob(str(base) + '/' + pattern.lstrip('/')), (
            f'{package}/setup.py globs {pattern!r}, which matches nothing')
