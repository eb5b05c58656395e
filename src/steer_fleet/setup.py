from setuptools import find_packages, setup

package_name = 'steer_fleet'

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
    description='steer-fleet: every drive of a fleet fitted on a Dask cluster into one '
                'Parquet table, and the population view.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'steer-fleet = steer_fleet.fleet_cli:main',
        ],
    },
)
