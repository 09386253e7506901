"""Issue 8, security basics: safe loaders only, nothing from a message or a bag reaches eval, a shell or a path.

A static (AST) scan of every module of the package; the dynamic side (hostile frame ids and strings
in a bag) is in test_robust_replay.py.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "flexmanip_estimator"
FILES = sorted(PKG.rglob("*.py"))

# calls that must not exist anywhere in the package
FORBIDDEN_CALLS = {
    "eval", "exec", "compile", "__import__", "input",
    "os.system", "os.popen", "os.execv", "os.execl", "os.spawnl", "os.spawnv",
    "yaml.load", "yaml.unsafe_load", "yaml.full_load", "yaml.load_all", "yaml.unsafe_load_all",
    "yaml.full_load_all",
    "pickle.load", "pickle.loads", "marshal.load", "marshal.loads", "shelve.open",
    "subprocess.getoutput", "subprocess.getstatusoutput",
}
FORBIDDEN_IMPORTS = {"pickle", "marshal", "shelve", "dill", "cloudpickle"}
# the only modules that may start a process, each with a fixed argv list and no shell: the replay's
# --through-node (the node) and a cold kernel compile's helpers (python -m ...estimation.kernel --helper)
SUBPROCESS_ALLOWED = {"replay/through_node.py", "estimation/kernel/coop.py"}


def _name(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = _name(node.value)
        return f"{base}.{node.attr}" if base else node.attr
    return ""


def _parse(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def test_the_scan_sees_the_package():
    rel = {str(p.relative_to(PKG)) for p in FILES}
    assert {"params.py", "io/convert.py", "estimation/estimator.py", "model/dynamics.py"} <= rel
    assert len(FILES) >= 20


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(PKG)))
def test_no_eval_exec_shell_or_unsafe_loader(path):
    tree = _parse(path)
    rel = str(path.relative_to(PKG))
    problems = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            name = _name(node.func)
            if name in FORBIDDEN_CALLS:
                problems.append(f"line {node.lineno}: {name}()")
            for kw in node.keywords:
                if kw.arg == "shell" and not (isinstance(kw.value, ast.Constant) and kw.value.value is False):
                    problems.append(f"line {node.lineno}: {name}(shell=...)")
                if kw.arg == "Loader":
                    problems.append(f"line {node.lineno}: {name}(Loader=...) (use yaml.safe_load)")
            if name.startswith("subprocess.") and rel not in SUBPROCESS_ALLOWED:
                problems.append(f"line {node.lineno}: {name}() outside {sorted(SUBPROCESS_ALLOWED)}")
            if name.startswith("subprocess.") and node.args and isinstance(node.args[0], ast.Constant | ast.JoinedStr):
                problems.append(f"line {node.lineno}: {name}() with a command string (argv list only)")
        elif isinstance(node, ast.Import | ast.ImportFrom):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            for m in mods:
                if m.split(".")[0] in FORBIDDEN_IMPORTS:
                    problems.append(f"line {node.lineno}: import {m}")
                if m.split(".")[0] == "subprocess" and rel not in SUBPROCESS_ALLOWED:
                    problems.append(f"line {node.lineno}: import subprocess outside {sorted(SUBPROCESS_ALLOWED)}")
    assert not problems, f"{rel}: " + "; ".join(problems)


def test_yaml_only_through_safe_load():
    """Every yaml.* call in the package is safe_load / safe_dump / dump (writing) or an exception class."""
    allowed = {"yaml.safe_load", "yaml.safe_dump", "yaml.dump", "yaml.safe_load_all"}
    seen = []
    for path in FILES:
        for node in ast.walk(_parse(path)):
            if isinstance(node, ast.Call) and _name(node.func).startswith("yaml."):
                seen.append((str(path.relative_to(PKG)), _name(node.func)))
    bad = [s for s in seen if s[1] not in allowed]
    assert not bad, bad
    assert ("params.py", "yaml.safe_load") in seen


def test_through_node_command_is_an_argv_list():
    """The one subprocess: the node, argv list, no shell; its inputs are the CLI's (never a bag's) strings."""
    from flexmanip_estimator.replay import through_node

    cmd = through_node._node_command("/tmp/p.yaml; rm -rf /", None, 0.5)
    assert isinstance(cmd, list) and cmd[-4:-2] == ["--params-file", "/tmp/p.yaml; rm -rf /"]
    src = (PKG / "replay/through_node.py").read_text(encoding="utf-8")
    assert "shell=True" not in src


def test_kernel_helper_command_is_fixed():
    """The cold compile's helpers: this interpreter, a fixed module and flag, no shell, nothing from outside."""
    src = (PKG / "estimation/kernel/coop.py").read_text(encoding="utf-8")
    assert '[sys.executable, "-m", "flexmanip_estimator.estimation.kernel", "--helper"]' in src
    assert "shell=True" not in src and src.count("subprocess.Popen(") == 1


def test_rosbags_reads_metadata_safely():
    """The bag metadata is read by rosbags with ruamel's safe loader and file names are reduced to names."""
    import rosbags.rosbag2.reader as r

    src = Path(r.__file__).read_text(encoding="utf-8")
    assert "YAML(typ='safe')" in src or 'YAML(typ="safe")' in src
    assert "PurePath(x).name" in src  # relative_file_paths cannot escape the bag folder
