"""``ros2 run redlink <exe>``: every executable of :data:`redlink_nodes.ament_index.EXECUTABLES`
is installed where ``ros2 run`` looks (``<prefix>/lib/redlink/<exe>``, with the package
marker and package.xml), and runs the node it names: given an invalid parameter, each
node executable exits with code 2 and one line naming the parameter.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from redlink_nodes.ament_index import EXECUTABLES, PACKAGE

PREFIX = Path(sys.prefix)


def test_package_is_indexed():
    assert (PREFIX / "share/ament_index/resource_index/packages" / PACKAGE).is_file()
    assert (PREFIX / "share" / PACKAGE / "package.xml").is_file()


@pytest.mark.parametrize("exe", sorted(EXECUTABLES))
def test_executable_is_installed(exe):
    path = PREFIX / "lib" / PACKAGE / exe
    assert path.is_file() and os.access(path, os.X_OK), path
    module, func = EXECUTABLES[exe].split(":")
    assert f"from {module} import {func}" in path.read_text(), path.read_text()


@pytest.mark.parametrize("exe", sorted(set(EXECUTABLES) - {"recorder"}))
def test_node_executable_rejects_a_bad_parameter(exe, ros_env, tmp_path):
    out = subprocess.run([str(PREFIX / "lib" / PACKAGE / exe), "--ros-args", "-p", "mechanism.preset:=7R"],
                         capture_output=True, text=True, env=ros_env, cwd=tmp_path, timeout=120)
    err = [line for line in out.stderr.splitlines() if line.strip()]
    assert out.returncode == 2, (out.returncode, out.stdout, out.stderr)
    assert len(err) == 1 and "mechanism.preset" in err[0] and "'7R'" in err[0], err
