from glob import glob

from setuptools import find_packages, setup

package_name = 'steer_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='steer developers',
    maintainer_email='steer@example.com',
    description='Launch files, parameter files, steer-demo and the loop fault harness: '
                'the steer nodes put together.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'steer-demo = steer_bringup.demo:main',
        ],
    },
)
