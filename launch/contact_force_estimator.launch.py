"""Start the contact-force estimator.

    ros2 launch flexmanip_estimator contact_force_estimator.launch.py \
        params_file:=my_rig.yaml namespace:=drone1 body_pose:=/vrpn_mocap/drone1/pose

Arguments: ``params_file`` (default: the installed config/paper_rig.yaml; key your own file ``/**:``
so that it applies under a namespace), ``namespace`` (default none), and one remap per input topic
(``body_pose``, ``body_twist``, ``markers``, ``input_wrench``: where that input comes from). The remaps
rename the node's default input topics (``topics.*`` of docs/interfaces.md); a params file that sets
``topics.*`` itself needs no remap.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "flexmanip_estimator"
EXECUTABLE = "contact_force_estimator"
NODE_NAME = "contact_force_estimator"
PARAMS_FILE = ("config", "paper_rig.yaml")  # in the package's share directory
# launch argument -> the node's default topic of that input (parameter topics.<argument>)
INPUT_TOPICS = {
    "body_pose": "/flexmanip/body/pose",
    "body_twist": "/flexmanip/body/twist",
    "markers": "/flexmanip/arm/markers",
    "input_wrench": "/flexmanip/input_wrench",
}


def generate_launch_description() -> LaunchDescription:
    """The launch description: the arguments above and the one node."""
    default_params = os.path.join(get_package_share_directory(PACKAGE), *PARAMS_FILE)
    arguments = [
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="ROS 2 params file of the estimator (keyed /**:)"),
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the node"),
    ]
    arguments += [
        DeclareLaunchArgument(name, default_value=topic, description=f"topic to read instead of {topic}")
        for name, topic in INPUT_TOPICS.items()
    ]
    node = Node(
        package=PACKAGE,
        executable=EXECUTABLE,
        name=NODE_NAME,
        namespace=LaunchConfiguration("namespace"),
        parameters=[LaunchConfiguration("params_file")],
        remappings=[(topic, LaunchConfiguration(name)) for name, topic in INPUT_TOPICS.items()],
        output="screen",
        emulate_tty=True,
    )
    return LaunchDescription([*arguments, node])
