"""The core (ros_pkgs/redlink) never imports rclpy or any ROS message package."""

import ast
import pathlib
import subprocess
import sys

CORE = pathlib.Path(__file__).resolve().parents[2] / "ros_pkgs" / "redlink"
FORBIDDEN = ("rclpy", "rosidl", "builtin_interfaces", "rcl_interfaces")


def imported_modules(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


def test_no_ros_import_in_the_core_sources():
    files = sorted(CORE.rglob("*.py"))
    assert len(files) > 10
    offenders = [(f.relative_to(CORE), m) for f in files for m in imported_modules(f)
                 if m.split(".")[0] in FORBIDDEN or m.split(".")[0].endswith("_msgs")]
    assert offenders == []


def test_importing_every_core_module_loads_no_ros():
    modules = sorted("redlink." + ".".join(p.relative_to(CORE).with_suffix("").parts).replace(".__init__", "")
                     for p in CORE.rglob("*.py"))
    code = ("import importlib, sys\n"
            f"for m in {modules!r}: importlib.import_module(m.rstrip('.'))\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('rclpy',) or m.split('.')[0].endswith('_msgs')]\n"
            "print(bad); sys.exit(1 if bad else 0)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
