"""launch/contact_force_estimator.launch.py: compiles, names only parameters and topics that exist, and
starts a namespaced node that gets the params file's values.

``launch``/``launch_ros`` are not on PyPI: without them the file is evaluated against the stand-ins of
test/launch_stub.py, which also build the command line launch_ros would run.
"""

from __future__ import annotations

import os
import runpy
import subprocess
from pathlib import Path

import pytest
from helpers.launch_stub import command_line, console_script, load
from helpers.ros import stop_process, wait_for

from flexmanip_estimator.params import NODE_NAME, SPECS

ROOT = Path(__file__).resolve().parents[2]
LAUNCH = ROOT / "launch" / "contact_force_estimator.launch.py"
INPUTS = ("body_pose", "body_twist", "markers", "input_wrench")
ARGUMENTS = {"params_file", "namespace", *INPUTS}


def _share(package: str) -> str:
    assert package == "flexmanip_estimator", package
    return str(ROOT)  # the source tree has the share directory's layout (config/, launch/)


def test_compiles() -> None:
    compile(LAUNCH.read_text(encoding="utf-8"), str(LAUNCH), "exec")


def test_names_only_parameters_and_topics_that_exist() -> None:
    ld = load(LAUNCH, _share)
    assert set(ld.arguments) == ARGUMENTS
    package, executable, args = command_line(ld)
    assert package == "flexmanip_estimator"
    console_script(ROOT / "setup.py", executable)  # an executable that setup.py installs
    assert args[:3] == ["--ros-args", "-r", f"__node:={NODE_NAME}"]
    params = Path(args[args.index("--params-file") + 1])
    assert params == ROOT / "config" / "paper_rig.yaml" and params.is_file()
    remaps = dict(args[i + 1].split(":=", 1) for i in range(len(args) - 1) if args[i] == "-r")
    for name in INPUTS:  # each input argument renames that input's default topic; identity by default
        topic = SPECS[f"topics.{name}"].default
        assert ld.arguments[name].default_value == topic, name
        assert remaps[topic] == topic, name


def test_launch_ros_generates_the_description(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("launch_ros", reason="launch_ros is not importable (it is not on PyPI; a ROS 2 Jazzy "
                                             "install has it): the stand-in tests above check the file instead")
    import ament_index_python.packages as ament
    from launch import LaunchDescription

    monkeypatch.setattr(ament, "get_package_share_directory", _share)
    ld = runpy.run_path(str(LAUNCH))["generate_launch_description"]()
    assert isinstance(ld, LaunchDescription)
    assert {a.name for a in ld.get_launch_arguments()} == ARGUMENTS


def test_namespaced_node_gets_the_params_files_values(tmp_path: Path) -> None:
    """The shipped file's ``/**:`` key applies under a namespace (a node-name key was silently ignored)."""
    rclpy = pytest.importorskip("rclpy")
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor

    text = (ROOT / "config" / "paper_rig.yaml").read_text(encoding="utf-8")
    assert "      mass: 1.377 " in text
    params = tmp_path / "rig1.yaml"
    params.write_text(text.replace("      mass: 1.377 ", "      mass: 2.5 ", 1), encoding="utf-8")
    _, executable, args = command_line(load(LAUNCH, _share), {
        "namespace": "rig1", "params_file": str(params), "body_pose": "/mocap/rig1/pose"})
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])))
    proc = subprocess.Popen([*console_script(ROOT / "setup.py", executable), *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    probe = rclpy.create_node("launch_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(probe)
    try:
        client = probe.create_client(GetParameters, f"/rig1/{NODE_NAME}/get_parameters")
        assert client.wait_for_service(timeout_sec=30.0), "namespaced node did not come up"
        fut = client.call_async(GetParameters.Request(names=["body.mass", "link.mode_shape"]))
        executor.spin_until_future_complete(fut, timeout_sec=10.0)
        mass, shape = fut.result().values
        assert mass.double_value == 2.5
        assert shape.string_value == "tensioned"

        def subscribed() -> bool:
            infos = probe.get_subscriptions_info_by_topic("/mocap/rig1/pose")
            return any(i.node_name == NODE_NAME and i.node_namespace == "/rig1" for i in infos)

        assert wait_for(subscribed, timeout=10.0), "the body_pose remap did not apply"
    finally:
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown(context=context)
        stop_process(proc)
    assert proc.returncode == 0, proc.stdout.read() if proc.stdout else ""
