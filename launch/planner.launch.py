"""
Start the nco2 planner with the package's default parameters.

    ros2 launch nco2_ros planner.launch.py namespace:=robot1 params_file:=my_planner.yaml

Needs launch_ros (a ROS 2 installation); not tested in this repository.
"""

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    defaults = Path(get_package_share_directory('nco2_ros')) / 'config' / 'planner.yaml'
    return LaunchDescription([
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the node and its topics'),
        DeclareLaunchArgument('params_file', default_value=str(defaults),
                              description='parameter file (key /**/nco2_planner)'),
        Node(package='nco2_ros', executable='planner', name='nco2_planner',
             namespace=LaunchConfiguration('namespace'),
             parameters=[LaunchConfiguration('params_file')], output='screen'),
    ])
