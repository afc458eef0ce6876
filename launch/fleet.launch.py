"""A fleet: ``ros2 launch mppi_guidance_ros fleet.launch.py vehicles:=uav1,uav2,uav3``.

Every vehicle gets its virtual target, NDO and simulator in its namespace (vehicle.launch.py's nodes, in real time
on the wall clock: the simulators do not publish /clock), vehicle ``i`` (0-based) started and flying the shipped
path ``5 i`` m north of vehicle 0's; ONE ``mppi_controller`` (fleet mode, docs/NODES.md "Fleet") serves them all.
Every engine of the fleet (the batched kernel on CUDA, the per-vehicle jit on the CPU) flies the shipped controller
as the file sets it.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction

from mppi_guidance_ros.launch_support import ARGUMENTS, fleet_nodes

FLEET_ARGUMENTS = ("ndo", "simulator", "params_file", "device", "lifecycle", "log_level")


def generate_launch_description():
    args = [DeclareLaunchArgument("vehicles", default_value="uav1,uav2", description="the vehicles' namespaces")]
    args += [DeclareLaunchArgument(n, default_value=d, description=t) for n, d, t in ARGUMENTS if n in FLEET_ARGUMENTS]
    return LaunchDescription(args + [OpaqueFunction(function=fleet_nodes)])
