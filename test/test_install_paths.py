"""What every install path of the package needs, checked without a colcon build (that is test_colcon_build.py).

One version string (package.xml), the ament_python executables declared as console scripts and present
as launchers in the venv prefix, a rosdep key in package.xml for every third-party module the code
and the tests import, and the repair of the ROS wheels' exported CMake targets that `make setup` runs.
"""

from __future__ import annotations

import ast
import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
BUILD_MSGS = REPO / "scripts" / "build_msgs.sh"

#: the executables `ros2 run rc_verifier <name>` offers, and the function each runs
EXECUTABLES = {
    "node": "rc_verifier.ros.node:run",
    "example_controller": "rc_verifier.ros.example_controller:main",
    "rc-verifier": "rc_verifier.cli:main",
}

#: top-level module -> rosdep key that installs it (ros/rosdistro rosdep/python.yaml, or the ROS package name)
ROSDEP_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "sympy": "python3-sympy",
    "mpmath": "python3-sympy",  # a dependency of sympy, with no key of its own
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "numba": "python3-numba",
    "llvmlite": "python3-numba",  # numba's compiler, installed with it
    "rosbags": "python3-rosbags-pip",
    "mcap": "mcap-ros2-support",  # no key of its own; mcap-ros2-support requires it
    "mcap_ros2": "mcap-ros2-support",
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
}
#: imported only inside try/except ImportError, with a fallback (zstandard: MCAP chunk compression;
#: dask/distributed: setup.py's `distributed` extra, rc_verifier/distributed.py; no rosdep key exists)
OPTIONAL = {"zstandard", "dask", "distributed"}
#: this repository's own top-level modules and folders
OWN = {"rc_verifier", "bench", "test", "conftest", "scripts"}


def manifest() -> ET.Element:
    return ET.parse(REPO / "package.xml").getroot()


def depends(*tags: str) -> set[str]:
    """The keys of package.xml's dependency elements of the given tags."""
    root = manifest()
    return {(e.text or "").strip() for tag in tags for e in root.findall(tag)}


def test_one_version_string() -> None:
    """setup.py reads the version from package.xml; the installed metadata and the interface package agree."""
    version = (manifest().findtext("version") or "").strip()
    assert re.fullmatch(r"\d+\.\d+\.\d+", version), version
    proc = subprocess.run(
        [sys.executable, "setup.py", "--version"], cwd=REPO, capture_output=True, text=True, timeout=60, check=True
    )
    assert proc.stdout.strip().splitlines()[-1] == version, proc.stdout
    assert 'version="' not in (REPO / "setup.py").read_text(), "a second version string in setup.py"
    msgs_version = (ET.parse(REPO / "msg_defs" / "package.xml").getroot().findtext("version") or "").strip()
    assert msgs_version == version, "msg_defs/package.xml and package.xml are released together"
    assert importlib.metadata.version("rc_verifier") == version, "run `make setup` (the venv holds an older install)"


def test_executables_are_console_scripts() -> None:
    """The executables are setup.py console scripts, so colcon, `pip install` and `pip install -e` all get them."""
    eps = {ep.name: ep.value for ep in importlib.metadata.distribution("rc_verifier").entry_points if ep.group == "console_scripts"}
    for name, target in EXECUTABLES.items():
        assert eps.get(name) == target, (name, eps)
    cfg = (REPO / "setup.cfg").read_text()
    assert re.search(r"(?m)^install_scripts\s*=\s*\$base/lib/rc_verifier\s*$", cfg), "colcon must install them in lib/rc_verifier"


def test_venv_prefix_has_the_launchers() -> None:
    """`make setup` makes the venv a ROS prefix: lib/rc_verifier/<exe> for the executables `ros2 run` would find."""
    for name, target in EXECUTABLES.items():
        if name == "rc-verifier":
            continue  # the venv's bin/rc-verifier is the command-line tool
        launcher = VENV / "lib" / "rc_verifier" / name
        assert launcher.is_file() and os.access(launcher, os.X_OK), f"{launcher} missing: run `make setup`"
        module = target.split(":")[0]
        assert f"import {module} as entry" in launcher.read_text(), f"{launcher} does not run {target}"


def third_party_imports() -> dict[str, set[str]]:
    """Top-level modules imported by rc_verifier/ (runtime) and test/ (tests) that are neither stdlib nor ours."""
    found: dict[str, set[str]] = {"exec": set(), "test": set()}
    helpers = {path.stem for path in (REPO / "test").glob("*.py")}  # the tests' own helper modules (node_process_helpers, ...)
    for kind, folder in (("exec", "rc_verifier"), ("test", "test"), ("exec", "launch_scripts")):
        for path in (REPO / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top not in sys.stdlib_module_names and top not in OWN and top not in helpers and not top.startswith("test_"):
                        found[kind].add(top)
    return found


def test_package_xml_declares_every_import() -> None:
    """rosdep can install everything the node and the tests import: each has its key in package.xml."""
    runtime = depends("exec_depend", "depend")
    tests = runtime | depends("test_depend")
    imports = third_party_imports()
    assert "matplotlib" in imports["exec"] and "rclpy" in imports["exec"], "the import scan found too little"
    for kind, declared in (("exec", runtime), ("test", tests)):
        for module in sorted(imports[kind] - OPTIONAL):
            key = ROSDEP_KEYS.get(module, module)  # ROS packages: the module is the package name
            assert key in declared, f"{module} ({kind}) needs <{kind}_depend>{key}</{kind}_depend> in package.xml"


@pytest.fixture
def fake_venv(tmp_path: Path) -> Path:
    """A venv that runs this interpreter but has its own share/: one target naming the wheels' build machine."""
    root = tmp_path / "venv"
    root.mkdir()
    shutil.copy(VENV / "pyvenv.cfg", root / "pyvenv.cfg")
    for sub in ("bin", "lib"):
        (root / sub).symlink_to(VENV / sub)
    cmake = root / "share" / "fake_msgs" / "cmake"
    cmake.mkdir(parents=True)
    (cmake / "export_fake_msgs__rosidl_generator_pyExport.cmake").write_text(
        "set_target_properties(fake_msgs::fake_msgs__rosidl_generator_py PROPERTIES\n"
        '  INTERFACE_INCLUDE_DIRECTORIES "/opt/python/cp311-cp311/include/python3.11;'
        "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include;"
        '${_IMPORT_PREFIX}/include/fake_msgs;/usr/include"\n)\n'
    )
    (cmake / "fake_msgsConfig.cmake").write_text("# no targets here\n")
    return root


def test_fix_targets_rewrites_the_wheels_include_dirs(fake_venv: Path) -> None:
    """`build_msgs.sh --fix-targets` points missing Python/numpy include dirs at the venv interpreter's, once."""
    target = fake_venv / "share" / "fake_msgs" / "cmake" / "export_fake_msgs__rosidl_generator_pyExport.cmake"
    env = {k: v for k, v in os.environ.items() if k != "_ROS_WHEELS_BOOTSTRAP_COMPLETE"}
    where = "import sysconfig, numpy; print(sysconfig.get_paths()['include']); print(numpy.get_include())"
    expected = subprocess.run(
        [str(fake_venv / "bin" / "python"), "-c", where], env=env, capture_output=True, text=True, timeout=60, check=True
    ).stdout.split()
    runs = [
        subprocess.run(["bash", str(BUILD_MSGS), "--fix-targets", str(fake_venv)], env=env, capture_output=True, text=True, timeout=60)
        for _ in range(2)
    ]
    for proc in runs:
        assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "rewrote 1 file(s)" in runs[0].stdout and "rewrote 0 file(s)" in runs[1].stdout, [p.stdout for p in runs]
    (dirs,) = re.findall(r'INTERFACE_INCLUDE_DIRECTORIES "([^"]*)"', target.read_text())
    assert dirs.split(";") == [*expected, "${_IMPORT_PREFIX}/include/fake_msgs", "/usr/include"], dirs


def test_venv_cmake_targets_repaired() -> None:
    """After `make setup` no exported target of the venv names an include dir that does not exist here."""
    bad = []
    for f in sorted(VENV.glob("share/*/cmake/*.cmake")):
        for dirs in re.findall(r'INTERFACE_INCLUDE_DIRECTORIES "([^"]*)"', f.read_text()):
            bad += [f"{f.relative_to(VENV)}: {d}" for d in dirs.split(";") if d and "$" not in d and not os.path.exists(d)]
    assert not bad, "run `make setup` (scripts/build_msgs.sh --fix-targets .venv):\n" + "\n".join(bad[:10])
