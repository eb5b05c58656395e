from setuptools import find_packages, setup

package_name = 'steer_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='steer developers',
    maintainer_email='steer@example.com',
    description='Closed-loop driving simulator node of the steer workspace.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'simulator = steer_sim.simulator_node:main',
            'replay = steer_sim.replay_node:main',
            'steer-record = steer_sim.record:main',
        ],
    },
)
