"""
package.xml names what the package imports.

Every third-party import under poem_ros/ maps to an exec_depend.
"""

from __future__ import annotations

import ast
from pathlib import Path
import sys
import xml.etree.ElementTree as ET

ROOT = Path(__file__).resolve().parents[1]

ROSDEP = {
    'numpy': 'python3-numpy',
    'scipy': 'python3-scipy',
    'yaml': 'python3-yaml',
    'matplotlib': 'python3-matplotlib',
    'sklearn': 'python3-sklearn',
    'tqdm': 'python3-tqdm',
    'torch': 'python3-pytorch-pip',
    'rosbags': 'python3-rosbags-pip',
    'gymnasium': 'python3-gymnasium-pip',
    'backports': 'python3-rosbags-pip',
    'threadpoolctl': 'python3-sklearn',
    'onnxruntime': 'python3-onnxruntime-pip',
    'pyarrow': 'python3-pyarrow-pip',
}
"""Python module -> rosdep key (backports.zstd is what rosbags decompresses with; it comes with
rosbags; threadpoolctl, which caps scikit-learn's threads, comes with scikit-learn)."""

EXTRAS = {
    'd3rlpy': 'baselines',
    'structlog': 'baselines',
    'mujoco': 'mujoco',
    'ray': 'scale',
    'minari': 'minari',
    'onnx': 'onnx',
    'onnxscript': 'onnx',
}
"""Modules of an optional extra of setup.py (imported only where that extra is used; structlog
comes with d3rlpy; onnx and onnxscript, the exporter's, have no rosdep key: pip installs them)."""


def _imports() -> set[str]:
    """Top-level modules imported anywhere under poem_ros/."""
    found: set[str] = set()
    for path in (ROOT / 'poem_ros').rglob('*.py'):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found.update(a.name.split('.')[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                found.add(node.module.split('.')[0])
    return found


def test_every_third_party_import_is_an_exec_depend() -> None:
    depends = {e.text for e in ET.parse(ROOT / 'package.xml').getroot().iter('exec_depend')}
    third_party = (
        _imports() - set(sys.stdlib_module_names) - {'poem_ros', 'compression'}
    )  # compression: 3.14's zstd
    ros = {m for m in third_party if m not in ROSDEP and m not in EXTRAS}
    missing = sorted({ROSDEP[m] for m in third_party if m in ROSDEP} - depends) + sorted(
        ros - depends
    )
    assert not missing, f'package.xml lacks exec_depend(s) {missing}'
    setup = (ROOT / 'setup.py').read_text()
    assert all(f"'{extra}'" in setup for extra in {EXTRAS[m] for m in third_party if m in EXTRAS})


def test_the_license_package_xml_declares_ships() -> None:
    license_ = ET.parse(ROOT / 'package.xml').getroot().findtext('license')
    assert license_ == 'Apache-2.0'
    text = (ROOT / 'LICENSE').read_text()
    assert 'Apache License' in text and 'Version 2.0, January 2004' in text
