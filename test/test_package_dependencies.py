"""package.xml declares every package the code imports (lazy imports included): each ROS package by its name,
each Python library by its rosdep key; the GPU's CuPy is the optional extra of setup.py, not a dependency."""

import ast
import os
import sys
import xml.etree.ElementTree as ET

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Python libraries -> their rosdep keys (docs/NODES.md, packaging; the -pip keys: rosdep/mppi_guidance_ros.yaml)
PY_KEYS = {"numpy": "python3-numpy", "numba": "python3-numba", "yaml": "python3-yaml",
           "matplotlib": "python3-matplotlib", "mcap": "python3-mcap-pip", "mcap_ros2": "python3-mcap-ros2-support-pip"}
OPTIONAL = {"cupy", "ray"}   # setup.py extras_require["gpu"], ["ray"]: every use is guarded (cuda_status, ray_status)
# ROS packages that are not on PyPI (apt's ros-jazzy-launch-ros has them): imported by launch_support.py alone,
# which only the launch files import
NOT_ON_PYPI = {"launch", "launch_ros"}


def _imports() -> set:
    names = set()
    for d, _, files in os.walk(os.path.join(ROOT, "mppi_guidance_ros")):
        for f in files:
            if f.endswith(".py"):
                with open(os.path.join(d, f), encoding="utf-8") as fh:
                    tree = ast.parse(fh.read())
                for n in ast.walk(tree):
                    if isinstance(n, ast.Import):
                        names |= {a.name.split(".")[0] for a in n.names}
                    elif isinstance(n, ast.ImportFrom) and n.level == 0 and n.module:
                        names.add(n.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n != "mppi_guidance_ros"}


def _depends() -> set:
    root = ET.parse(os.path.join(ROOT, "package.xml")).getroot()
    return {e.text.strip() for e in root if e.tag in ("depend", "exec_depend", "build_export_depend")}


def test_every_imported_package_is_declared():
    deps, missing = _depends(), []
    for name in sorted(_imports() - OPTIONAL):
        key = PY_KEYS.get(name, name)   # a ROS package is declared by its own name
        if key not in deps:
            missing.append(f"{name} (package.xml: <exec_depend>{key}</exec_depend>)")
    assert not missing, missing


def test_the_ros_packages_among_the_imports_are_known_to_this_environment():
    """Each import without a rosdep key is a ROS package (its share/<name>/package.xml is installed), so that the
    check above names it by its ROS name."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory  # noqa: PLC0415

    def is_ros(name):
        try:
            return os.path.exists(os.path.join(get_package_share_directory(name), "package.xml"))
        except (PackageNotFoundError, ValueError, OSError):   # (OSError: no AMENT_PREFIX_PATH)
            return os.path.exists(os.path.join(sys.prefix, "share", name, "package.xml"))   # the PyPI wheels

    unknown = [n for n in sorted(_imports() - OPTIONAL - set(PY_KEYS) - NOT_ON_PYPI) if not is_ros(n)]
    assert not unknown, unknown


def test_only_the_launch_support_imports_the_launch_system():
    """``launch`` / ``launch_ros`` are not on PyPI: no module but launch_support.py may need them."""
    users = []
    for d, _, files in os.walk(os.path.join(ROOT, "mppi_guidance_ros")):
        for f in files:
            if f.endswith(".py"):
                path = os.path.join(d, f)
                with open(path, encoding="utf-8") as fh:
                    tree = ast.parse(fh.read())
                mods = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
                mods |= {n.module.split(".")[0] for n in ast.walk(tree)
                         if isinstance(n, ast.ImportFrom) and n.level == 0 and n.module}
                if mods & NOT_ON_PYPI:
                    users.append(os.path.relpath(path, ROOT))
    assert users == [os.path.join("mppi_guidance_ros", "launch_support.py")], users
