"""ament_python package flexmanip_estimator (also pip-installable for replay and tests)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "flexmanip_estimator"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "bench"]),
    package_data={package_name: ["py.typed"]},  # PEP 561: the package's annotations are for its users too
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
    ],
    # numba >= 0.59: the first with Python 3.12 (Ubuntu 24.04, Jazzy's platform, ships python3-numba 0.59);
    # the kernels use nothing newer (explicit signatures with tuples of arrays, cache, nogil, error_model,
    # disable_compile). Kept equal to package.xml's python3-numba version_gte (test_package_xml.py).
    install_requires=["setuptools", "numpy", "scipy", "pyyaml", "numba>=0.59"],
    extras_require={
        "replay": ["rosbags>=0.10", "matplotlib"],
        "sim": ["mujoco>=3.2", "rosbags>=0.10"],
    },
    zip_safe=False,  # PEP 561: a typed package is not used zipped
    maintainer="flexmanip_estimator developers",
    maintainer_email="dev@flexmanip.invalid",
    description="Contact-force estimation for a floating-base flexible manipulator (ROS 2 Jazzy).",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "contact_force_estimator = flexmanip_estimator.ros.main:main",
            "flexmanip-replay = flexmanip_estimator.replay.cli:main",
            "flexmanip-simulate = flexmanip_estimator.sim.cli:main",
        ],
    },
)
