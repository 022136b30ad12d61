"""colcon builds both packages of this repository against the venv's ROS wheels.

Runs ``colcon build --paths . msg_defs`` from the repository root with every
colcon directory (build, install, log) in pytest's tmp_path, so the repository
and the venv are left as they were. Takes about 20 s on 2 cores.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
FIX = REPO / "scripts" / "fix_wheel_targets.cmake"
PYVER = f"python{sys.version_info.major}.{sys.version_info.minor}"
TIMEOUT_S = 300


def colcon_env() -> dict[str, str]:
    """Environment for colcon: the venv as ROS/CMake prefix, DDS kept off the network."""
    env = dict(os.environ)
    for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        env[var] = os.pathsep.join(p for p in (str(VENV), env.get(var, "")) if p)
    env["PATH"] = os.pathsep.join((str(VENV / "bin"), env.get("PATH", "")))
    if env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") not in ("LOCALHOST", "OFF"):
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "OFF"
    env.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
    return env


def tail(text: str, lines: int = 60) -> str:
    """The last ``lines`` lines of ``text``, for assertion messages."""
    return "\n".join(text.splitlines()[-lines:])


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Run colcon build once for the module; return its install base."""
    if importlib.util.find_spec("colcon_core") is None:
        pytest.skip(
            "colcon is not importable in this interpreter (pip install -e '.[ros]')"
        )
    colcon = VENV / "bin" / "colcon"
    assert colcon.is_file(), f"colcon_core is importable but {colcon} is missing"
    assert FIX.is_file(), f"{FIX} is missing"
    base = tmp_path_factory.mktemp("colcon")
    cmd = [
        str(colcon),
        "--log-base", str(base / "log"),
        "build",
        "--paths", ".", "msg_defs",
        "--build-base", str(base / "build"),
        "--install-base", str(base / "install"),
        "--event-handlers", "console_direct-",
        "--cmake-args",
        f"-DCMAKE_PROJECT_INCLUDE={FIX}",
        f"-DPython3_EXECUTABLE={sys.executable}",
        "-DBUILD_TESTING=OFF",
        "-DCMAKE_BUILD_TYPE=Release",
    ]  # fmt: skip
    proc = subprocess.run(
        cmd,
        cwd=REPO,
        env=colcon_env(),
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, (
        f"colcon build failed (rc={proc.returncode}):\n{tail(output)}"
    )
    assert "2 packages finished" in output, tail(output)
    return base / "install"


@pytest.mark.parametrize("pkg", ["rc_verifier_msgs", "rc_verifier"])
def test_package_built(colcon_install: Path, pkg: str) -> None:
    """colcon discovered, built and installed the package (its own prefix, isolated layout)."""
    prefix = colcon_install / pkg
    assert (prefix / "share" / "colcon-core" / "packages" / pkg).is_file()
    assert (
        prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg
    ).is_file()
    assert (prefix / "share" / pkg / "package.xml").is_file()
    assert (prefix / "share" / pkg / "package.sh").is_file()


def test_msgs_installed(colcon_install: Path) -> None:
    """The interface package installed its Python package, libraries and definitions."""
    prefix = colcon_install / "rc_verifier_msgs"
    pkg_dir = prefix / "lib" / PYVER / "site-packages" / "rc_verifier_msgs"
    assert (pkg_dir / "msg" / "_verification_status.py").is_file()
    assert (pkg_dir / "action" / "_verify.py").is_file()
    assert list(pkg_dir.glob("rc_verifier_msgs_s__rosidl_typesupport_c*.so"))
    assert (prefix / "lib" / "librc_verifier_msgs__rosidl_generator_py.so").is_file()
    share = prefix / "share" / "rc_verifier_msgs"
    for rel in (
        "msg/VerificationStatus.msg",
        "msg/WitnessTrajectory.msg",
        "action/Verify.action",
    ):
        assert (share / rel).is_file(), rel
    groups = prefix / "share" / "ament_index" / "resource_index" / "rosidl_interfaces"
    assert "action/Verify.action" in (groups / "rc_verifier_msgs").read_text()


def test_msgs_importable_from_install(colcon_install: Path) -> None:
    """The colcon-built rc_verifier_msgs (not the venv's copy) imports and has the action."""
    prefix = colcon_install / "rc_verifier_msgs"
    env = colcon_env()
    env["PYTHONPATH"] = os.pathsep.join(
        p
        for p in (
            str(prefix / "lib" / PYVER / "site-packages"),
            env.get("PYTHONPATH", ""),
        )
        if p
    )
    env["LD_LIBRARY_PATH"] = os.pathsep.join(
        p for p in (str(prefix / "lib"), env.get("LD_LIBRARY_PATH", "")) if p
    )
    code = (
        "import rc_verifier_msgs\n"
        "from rc_verifier_msgs.msg import VerificationStatus\n"
        "from rc_verifier_msgs.action import Verify\n"
        "assert VerificationStatus.OVER_BUDGET == 3\n"
        "assert 'status' in Verify.Result.get_fields_and_field_types()\n"
        "print(rc_verifier_msgs.__file__)\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()).resolve().is_relative_to(prefix.resolve()), (
        proc.stdout
    )


def test_rc_verifier_installed(colcon_install: Path) -> None:
    """The ament_python package put its scripts in lib/<pkg> (what `ros2 run` looks in)."""
    prefix = colcon_install / "rc_verifier"
    exe_dir = prefix / "lib" / "rc_verifier"
    assert exe_dir.is_dir()
    assert (exe_dir / "rc-verifier").is_file(), sorted(
        p.name for p in exe_dir.iterdir()
    )
    assert (
        prefix / "lib" / PYVER / "site-packages" / "rc_verifier" / "__init__.py"
    ).is_file()
    installed = (prefix / "share" / "rc_verifier" / "package.xml").read_text()
    assert installed == (REPO / "package.xml").read_text()
    assert not (prefix / "bin").exists(), "scripts must go to lib/rc_verifier, not bin"
