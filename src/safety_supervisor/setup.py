from setuptools import find_packages, setup

package_name = 'safety_supervisor'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ACC stack maintainers',
    maintainer_email='acc-maintainers@example.com',
    description=('Independent safety supervisor of the ACC command path: kinematic margin, '
                 'limits, watchdog.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'safety_supervisor = safety_supervisor.node:main'
        ],
    },
)
