from setuptools import find_packages, setup

package_name = 'steer_estimator'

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
    description='Parameter estimation of the cybernetic steering model, uncertainty, '
                'identifiability, the steer-fit command and the estimator node.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'steer-fit = steer_estimator.cli:main',
            'steer-track = steer_estimator.track:main',
            'estimator = steer_estimator.estimator_node:main',
        ],
    },
)
