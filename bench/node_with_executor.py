"""Run the real node ``contact_force_estimator`` with a chosen executor, without editing it.

``ros/node.py`` has no parameter for its executor (its ``main`` calls the module-level
``make_executor()``), so this launcher replaces that function and calls the node's own
``main``; everything else (parameters, QoS, callbacks) is the node's code::

    python bench/node_with_executor.py --executor events --ros-args --params-file config/paper_rig.yaml
"""

from __future__ import annotations

import sys

from passthrough_node import EXECUTORS, make_executor


def main(argv: list[str] | None = None) -> int:
    """Strip ``--executor NAME`` from argv, patch ``node.make_executor`` and run ``node.main``."""
    argv = list(sys.argv if argv is None else argv)
    name = "single"
    if "--executor" in argv:
        i = argv.index("--executor")
        name = argv[i + 1]
        del argv[i : i + 2]
    if name not in EXECUTORS:
        raise SystemExit(f"unknown executor {name!r}, expected one of {EXECUTORS}")
    from flexmanip_estimator.ros import node

    node.make_executor = lambda: make_executor(name)
    return node.main(argv)


if __name__ == "__main__":
    sys.exit(main())
