"""A ROS user's colcon build of this repository, exactly as the README shows it, and the node it installs.

A clean copy of the repository (the files git tracks, plus new ones it does not ignore) gets a
``.venv`` link to this venv (what ``make setup`` leaves in a clone), and a shell with nothing ROS
sourced runs :data:`COLCON_COMMAND` in it, the README's command word for word: no extra CMake
arguments, so the venv's exported CMake targets must have been repaired by ``make setup``. The
build runs once per module (about 1-2 min on 2 cores); every check of the installed tree reuses it,
among them ``install/rc_verifier/lib/rc_verifier/node`` started as its own process with a
parameter file and a namespace, which must answer on its namespaced topics with the file's values.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
VENV = Path(sys.prefix)
PYVER = f"python{sys.version_info.major}.{sys.version_info.minor}"
TIMEOUT_S = 600
#: the command the README gives, from the repository root of a clone after `make setup`
COLCON_COMMAND = "source .venv/bin/activate && colcon build --paths . msg_defs"
#: what a shell has after sourcing a ROS setup file or activating a venv: none of it may leak into the build
SOURCED = (
    "AMENT_PREFIX_PATH",
    "CMAKE_PREFIX_PATH",
    "COLCON_PREFIX_PATH",
    "PYTHONPATH",
    "PYTHONHOME",
    "LD_LIBRARY_PATH",
    "VIRTUAL_ENV",
    "VIRTUAL_ENV_PROMPT",
    "ROS_DISTRO",
    "ROS_VERSION",
    "ROS_PYTHON_VERSION",
    "_ROS_WHEELS_BOOTSTRAP_COMPLETE",
)
#: the file's ε for the process test: not the node's default (0.2), so only the file can have set it
FILE_EPS = 0.25
NAMESPACE = "/ns"
#: the first test that needs the clone also waits for its build (up to TIMEOUT_S): more than the suite's 300 s
pytestmark = pytest.mark.timeout(TIMEOUT_S + 300)


def fresh_shell_env(domain_id: int | None = None) -> dict[str, str]:
    """The environment of a new login shell: nothing ROS or venv sourced, DDS on the loopback only."""
    env = {k: v for k, v in os.environ.items() if k not in SOURCED and not k.startswith("COLCON_")}
    venv_bin = str(VENV / "bin")
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "/usr/bin:/bin").split(os.pathsep) if p != venv_bin)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return env


def tail(text: str, lines: int = 60) -> str:
    """The last ``lines`` lines of ``text``, for assertion messages."""
    return "\n".join(text.splitlines()[-lines:])


def clean_copy(dest: Path) -> Path:
    """Copy what a clone of the working tree holds (tracked files and new, not ignored ones) to ``dest``."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=REPO,
        capture_output=True,
        check=True,
    ).stdout.decode()
    for rel in filter(None, listed.split("\0")):
        src = REPO / rel
        if src.is_file():  # a tracked file deleted in the working tree is not in a clone of it either
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    (dest / ".venv").symlink_to(VENV)
    return dest


@pytest.fixture(scope="module")
def clone(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The colcon-built clean copy of the repository (build/, install/ and log/ inside it)."""
    if shutil.which("colcon", path=str(VENV / "bin")) is None:
        pytest.skip("colcon is not installed in this venv (make setup)")
    if shutil.which("cmake") is None:
        pytest.skip("cmake is not on PATH (apt-get install cmake g++)")
    root = clean_copy(tmp_path_factory.mktemp("clone"))
    proc = subprocess.run(
        ["bash", "-c", COLCON_COMMAND],
        cwd=root,
        env=fresh_shell_env(),
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        check=False,
    )
    output = proc.stdout + proc.stderr
    assert proc.returncode == 0, (
        f"`{COLCON_COMMAND}` failed (rc={proc.returncode}); has `make setup` repaired the venv's "
        f"CMake targets?\n{tail(output)}"
    )
    assert "2 packages finished" in output, tail(output)
    return root


@pytest.fixture(scope="module")
def colcon_install(clone: Path) -> Path:
    """The install base of that build."""
    return clone / "install"


def sourced(clone: Path, command: str) -> list[str]:
    """``command`` in a shell of ``clone`` that activated the venv and sourced the colcon install."""
    return ["bash", "-c", f"source .venv/bin/activate && source install/setup.bash && {command}"]


def test_readme_gives_the_tested_command() -> None:
    """The command this module runs is the one the README tells a ROS user to type."""
    assert COLCON_COMMAND in (REPO / "README.md").read_text(encoding="utf-8")


@pytest.mark.parametrize("pkg", ["rc_verifier_msgs", "rc_verifier"])
def test_package_built(colcon_install: Path, pkg: str) -> None:
    """colcon discovered, built and installed the package (its own prefix, isolated layout)."""
    prefix = colcon_install / pkg
    assert (prefix / "share" / "colcon-core" / "packages" / pkg).is_file()
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg).is_file()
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
    for rel in ("msg/VerificationStatus.msg", "msg/WitnessTrajectory.msg", "action/Verify.action"):
        assert (share / rel).is_file(), rel
    groups = prefix / "share" / "ament_index" / "resource_index" / "rosidl_interfaces"
    assert "action/Verify.action" in (groups / "rc_verifier_msgs").read_text()


def test_sourced_install_imports_its_own_packages(clone: Path, tmp_path: Path) -> None:
    """After ``source install/setup.bash`` both packages, and the action, import from install/, not the venv or the source."""
    code = (
        "import rc_verifier, rc_verifier_msgs\n"
        "from rc_verifier_msgs.msg import VerificationStatus\n"
        "from rc_verifier_msgs.action import Verify\n"
        "assert VerificationStatus().verdict == VerificationStatus.UNKNOWN\n"
        "assert 'status' in Verify.Result.get_fields_and_field_types()\n"
        "print(rc_verifier.__file__)\n"
        "print(rc_verifier_msgs.__file__)\n"
    )
    script = tmp_path / "where.py"  # a script outside the clone: its directory, not the clone, is sys.path[0]
    script.write_text(code)
    proc = subprocess.run(
        sourced(clone, f"python {script}"),
        cwd=clone,
        env=fresh_shell_env(),
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    ours, msgs = (Path(line).resolve() for line in proc.stdout.split())
    assert ours.is_relative_to((clone / "install" / "rc_verifier").resolve()), ours
    assert msgs.is_relative_to((clone / "install" / "rc_verifier_msgs").resolve()), msgs


def test_rc_verifier_installed(colcon_install: Path) -> None:
    """The ament_python package put its executables in lib/rc_verifier (where `ros2 run` and the launch file look)."""
    prefix = colcon_install / "rc_verifier"
    exe_dir = prefix / "lib" / "rc_verifier"
    assert exe_dir.is_dir()
    names = sorted(p.name for p in exe_dir.iterdir())
    for exe in ("node", "example_controller", "rc-verifier"):
        assert (exe_dir / exe).is_file() and os.access(exe_dir / exe, os.X_OK), names
    assert (prefix / "lib" / PYVER / "site-packages" / "rc_verifier" / "__init__.py").is_file()
    installed = (prefix / "share" / "rc_verifier" / "package.xml").read_text()
    assert installed == (REPO / "package.xml").read_text()
    share = prefix / "share" / "rc_verifier"
    assert (share / "launch" / "rc_verifier.launch.py").is_file()
    assert (share / "config" / "rc_verifier.params.yaml").is_file()
    assert not (prefix / "bin").exists(), "scripts must go to lib/rc_verifier, not bin"


def test_installed_node_with_params_file_and_namespace(clone: Path, tmp_path: Path) -> None:
    """``install/rc_verifier/lib/rc_verifier/node -r __ns:=/ns --params-file F``: its statuses come on
    /ns/rc_verifier/status and carry F's ε (not the default); SIGINT ends it with status 0."""
    from node_process_helpers import node_process, stop
    from node_published import FIRST_RUN_S
    from rc_verifier_msgs.msg import VerificationStatus

    from rc_verifier.ros.harness import VerifierClient

    source = (clone / "install" / "rc_verifier" / "share" / "rc_verifier" / "config" / "rc_verifier.params.yaml").read_text()
    params_text, n = re.subn(r"(?m)^(\s+eps:\s*)[0-9.eE+-]+", rf"\g<1>{FILE_EPS}", source)
    assert n == 1, "the installed params file has no single eps line"
    assert yaml.safe_load(params_text)["/**"]["ros__parameters"]["eps"] == FILE_EPS
    params = tmp_path / "params.yaml"
    params.write_text(params_text)

    exe = "install/rc_verifier/lib/rc_verifier/node"
    cmd = sourced(clone, f"exec {exe} --ros-args -r __ns:={NAMESPACE} --params-file {params}")
    with node_process(cmd, tmp_path / "node.log", cwd=clone, env=fresh_shell_env()) as node:
        client = VerifierClient(node.session, target=f"{NAMESPACE}/rc_verifier")
        client.wait_connected(timeout=30.0)
        first = client.wait_final(run_id=1, timeout=FIRST_RUN_S)
        assert first.eps == pytest.approx(FILE_EPS), (first.eps, first.detail)
        assert first.problem == "lane-keeping" and list(first.input_upper) == [0.3]
        assert first.verdict != VerificationStatus.ERROR, first.detail
        code = stop(node.proc, signal.SIGINT)
    assert code == 0, node.text()


def test_installed_example_controller_under_a_namespace(clone: Path, tmp_path: Path) -> None:
    """``install/rc_verifier/lib/rc_verifier/example_controller -r __ns:=/ns`` joins the graph as
    /ns/lane_controller with its gains as parameters; SIGINT ends it with status 0."""
    from node_process_helpers import node_process, stop, wait_for
    from rclpy.node import Node

    if not (clone / "rc_verifier" / "ros" / "example_controller.py").is_file():
        pytest.skip("rc_verifier/ros/example_controller.py is not in this tree yet")
    cmd = sourced(clone, f"exec install/rc_verifier/lib/rc_verifier/example_controller --ros-args -r __ns:={NAMESPACE} -p kp:=0.5")
    with node_process(cmd, tmp_path / "controller.log", cwd=clone, env=fresh_shell_env()) as node:
        probe = node.session.add(Node("graph_probe", context=node.session.context))

        def in_graph() -> bool:
            return ("lane_controller", NAMESPACE) in probe.get_node_names_and_namespaces()

        wait_for(in_graph, 30.0, f"{NAMESPACE}/lane_controller in the graph", node.proc)
        wait_for(lambda: "kp=0.5" in node.text(), 30.0, "the start-up line naming kp=0.5", node.proc)  # the gains it holds
        code = stop(node.proc, signal.SIGINT)
    assert code == 0, node.text()
