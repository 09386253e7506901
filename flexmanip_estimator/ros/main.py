"""Console script ``contact_force_estimator``: the node spun by :func:`.spin.run` until SIGINT/SIGTERM.

:func:`.spin.run` loads the compiled kernels (from numba's disk cache, or compiled: about a minute of CPU)
before the node is built, so before it subscribes, and logs how long that took, whether the cache was warm
and where it is (:func:`flexmanip_estimator.estimation.kernel.jit.load_info`).
"""

from __future__ import annotations

import sys

from flexmanip_estimator.ros.spin import run


def main(args: list[str] | None = None) -> int:
    """Exit 0 on SIGINT/SIGTERM, 1 with one line on a bad parameter, 2 if rclpy cannot start."""
    # the node module is imported here so that a test can swap its estimator factory before main() runs
    from flexmanip_estimator.ros.node import ContactForceEstimatorNode

    return run(ContactForceEstimatorNode, args)


if __name__ == "__main__":
    sys.exit(main())
