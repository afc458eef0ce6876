"""The guidance of one vehicle: ``ros2 launch mppi_guidance_ros vehicle.launch.py [name:=value ...]``.

Starts, in the namespace ``namespace``, the virtual target (the path from its params file or ``waypoints_in``), the
NDO wind estimator (``ndo``), a controller (``controller``: the MPPI controller or a baseline) and the simulator
(``simulator``; off on a real vehicle, whose stack publishes ``odom``), each with its shipped params file
(``share/mppi_guidance_ros/config/<node>.yaml``), then ``params_file`` if given (e.g. ``vehicle.yaml`` of the same
folder, or your own), then the arguments below. docs/NODES.md, "Launch files".
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction

from mppi_guidance_ros.launch_support import ARGUMENTS, vehicle_nodes


def generate_launch_description():
    return LaunchDescription([DeclareLaunchArgument(n, default_value=d, description=t) for n, d, t in ARGUMENTS]
                             + [OpaqueFunction(function=vehicle_nodes)])
