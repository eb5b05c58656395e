from setuptools import find_packages, setup

package_name = 'steer_model'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    package_data={package_name: ['data/*.json', 'data/vehicles/*.yaml']},
    include_package_data=True,
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='steer developers',
    maintainer_email='steer@example.com',
    description='Human-like cybernetic two-point steering model (G. Xin, 2016).',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'steer-simulate = steer_model.cli:main',
        ],
    },
)
