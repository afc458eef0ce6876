from glob import glob

from setuptools import find_packages, setup

package_name = 'mppi_guidance_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/config/scenarios', sorted(glob('config/scenarios/*.yaml'))),
        ('share/' + package_name + '/config/campaigns', sorted(glob('config/campaigns/*.yaml'))),
        ('share/' + package_name + '/config/rviz', sorted(glob('config/rviz/*.rviz'))),
        ('share/' + package_name + '/rosdep', sorted(glob('rosdep/*.yaml'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
    ],
    package_data={package_name + '.core.kernels': ['*.cu']},
    include_package_data=False,
    install_requires=['setuptools', 'numpy', 'pyyaml', 'matplotlib', 'mcap', 'mcap-ros2-support', 'numba'],
    extras_require={
        'gpu': ['cupy-cuda12x'],
        'ray': ['ray'],
        'test': ['pytest', 'hypothesis'],
    },
    zip_safe=True,
    maintainer='mppi_guidance_ros maintainers',
    maintainer_email='maintainers@example.com',
    description=(
        'GPU MPPI path-following guidance for UAVs with a nonlinear '
        'disturbance observer (ROS 2 Jazzy)'
    ),
    license='Apache-2.0',
    python_requires='>=3.10',
    entry_points={
        'console_scripts': [
            'mppi_guidance_demo = mppi_guidance_ros.cli:main',
            'mppi_guidance_campaign = mppi_guidance_ros.campaign_cli:main',
            'guidance_stack = mppi_guidance_ros.stack:entry_point',
            'uav_simulator = mppi_guidance_ros.nodes.uav_simulator:main',
            'ndo_estimator = mppi_guidance_ros.nodes.ndo_estimator:main',
            'virtual_target = mppi_guidance_ros.nodes.virtual_target:main',
            'mppi_controller = mppi_guidance_ros.nodes.mppi_controller:main',
            'pursuit_guidance = mppi_guidance_ros.nodes.pursuit_guidance:main',
            'l1_guidance = mppi_guidance_ros.nodes.l1_guidance:main',
            'npfg_guidance = mppi_guidance_ros.nodes.npfg_guidance:main',
        ],
    },
)
