"""Evaluate a ROS 2 launch file without ``launch``/``launch_ros`` (neither is on PyPI).

Stand-ins for the few classes the package's launch file uses record what it declares, and
:func:`command_line` turns its one Node into the command line launch_ros would run
(``--ros-args -r __node:=NAME -r __ns:=/NS --params-file F -r FROM:=TO``).
"""

from __future__ import annotations

import re
import runpy
import sys
import types
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any


class LaunchConfiguration:
    def __init__(self, name: str) -> None:
        self.name = name


class DeclareLaunchArgument:
    def __init__(self, name: str, default_value: str | None = None, description: str = "") -> None:
        self.name, self.default_value, self.description = name, default_value, description


class Node:
    def __init__(self, **kwargs: Any) -> None:
        self.kwargs = kwargs


class LaunchDescription:
    def __init__(self, entities: list[Any]) -> None:
        self.entities = list(entities)

    @property
    def arguments(self) -> dict[str, DeclareLaunchArgument]:
        return {e.name: e for e in self.entities if isinstance(e, DeclareLaunchArgument)}

    @property
    def nodes(self) -> list[Node]:
        return [e for e in self.entities if isinstance(e, Node)]


def load(path: Path, share_directory: Callable[[str], str]) -> LaunchDescription:
    """Run ``generate_launch_description()`` of ``path`` against the stand-ins."""
    mods = {name: types.ModuleType(name) for name in (
        "launch", "launch.actions", "launch.substitutions", "launch_ros", "launch_ros.actions",
        "ament_index_python", "ament_index_python.packages")}
    mods["launch"].LaunchDescription = LaunchDescription
    mods["launch.actions"].DeclareLaunchArgument = DeclareLaunchArgument
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration
    mods["launch_ros.actions"].Node = Node
    mods["ament_index_python.packages"].get_package_share_directory = share_directory
    saved = {name: sys.modules.get(name) for name in mods}
    sys.modules.update(mods)
    try:
        return runpy.run_path(str(path))["generate_launch_description"]()
    finally:
        for name, mod in saved.items():
            if mod is None:
                sys.modules.pop(name, None)
            else:
                sys.modules[name] = mod


def command_line(ld: LaunchDescription, arguments: Mapping[str, str] = {}) -> tuple[str, str, list[str]]:
    """(package, executable, ROS arguments) of the description's one node, as launch_ros runs it."""
    unknown = set(arguments) - set(ld.arguments)
    assert not unknown, f"not arguments of the launch file: {sorted(unknown)}"

    def value(x: Any) -> str:
        if isinstance(x, LaunchConfiguration):
            assert x.name in ld.arguments, f"LaunchConfiguration {x.name!r} is not a declared argument"
            return arguments.get(x.name, ld.arguments[x.name].default_value)
        return str(x)

    (node,) = ld.nodes
    kw = node.kwargs
    args = ["--ros-args", "-r", f"__node:={value(kw['name'])}"]
    ns = value(kw.get("namespace", ""))
    if ns:
        args += ["-r", f"__ns:={ns if ns.startswith('/') else '/' + ns}"]
    for p in kw.get("parameters", []):
        args += ["--params-file", value(p)]
    for src, dst in kw.get("remappings", []):
        args += ["-r", f"{value(src)}:={value(dst)}"]
    return value(kw["package"]), value(kw["executable"]), args


def console_script(setup_py: Path, executable: str) -> list[str]:
    """``python -c ...`` running the console script ``executable`` of setup.py from the source tree."""
    m = re.search(rf'"{re.escape(executable)} = ([\w.]+):(\w+)"', setup_py.read_text(encoding="utf-8"))
    assert m, f"{executable} is not a console script of {setup_py}"
    module, func = m.groups()
    return [sys.executable, "-c", f"import sys, {module} as m; sys.exit(m.{func}(sys.argv))"]
