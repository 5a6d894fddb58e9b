from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'nco2_ros'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={PACKAGE: ['weights/*.pt', 'weights/*.md', 'data/*.npz', 'py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', glob('config/*.yaml')),
        (f'share/{PACKAGE}/launch', glob('launch/*.launch.py')),
    ],
    # Dependencies are pinned in requirements.txt (pip) and named in package.xml (rosdep).
    install_requires=['setuptools'],
    extras_require={'test': ['pytest']},
    zip_safe=True,
    maintainer='nco2_ros developers',
    maintainer_email='nco2-ros@example.com',
    description='N(CO)^2 planner for stochastic orienteering with chance constraints',
    license='MIT',
    entry_points={
        'console_scripts': [
            'nco2-solve = nco2_ros.cli.solve:main',
            'nco2-mission = nco2_ros.cli.mission:main',
            'nco2-train = nco2_ros.cli.train:main',
            'nco2-plot-training = nco2_ros.cli.train:plot_main',
            'planner = nco2_ros.ros.planner:main',
            'nco2-calibrate = nco2_ros.ros.tools.calibrate:main',
        ],
    },
)
