"""ament_python packaging for dynmanip (builds with colcon on a ROS 2 Jazzy install, and with
pip into a virtual environment that takes ROS 2 from the PyPI wheels; see README.md)."""
from glob import glob

from setuptools import setup

package_name = 'dynmanip'

setup(
    name=package_name,
    version='0.1.0',
    packages=['dynmanip_core', 'dynmanip_ros'],
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        ('share/' + package_name + '/launch', sorted(glob('launch/*'))),
    ],
    python_requires='>=3.11',
    install_requires=['numpy', 'scipy>=1.16.3', 'pyyaml', 'matplotlib', 'threadpoolctl',
                      'numba>=0.64'],
    extras_require={'test': ['pytest', 'pytest-timeout', 'sympy']},
    zip_safe=True,
    maintainer='dynmanip maintainers',
    maintainer_email='maintainers@dynmanip.invalid',
    description='Dynamic nonprehensile manipulation with a one-joint direct-drive arm '
                '(Lynch and Mason 1996).',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'planner = dynmanip_ros.planner_node:main',
            'executor = dynmanip_ros.executor_node:main',
            'nsk_driver = dynmanip_ros.nsk_driver_node:main',
            'dynmanip = dynmanip_ros.cli:main',
        ],
    },
)
