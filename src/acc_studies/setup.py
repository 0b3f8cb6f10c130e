from glob import glob

from setuptools import find_packages, setup

package_name = 'acc_studies'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/sweeps', glob(package_name + '/sweeps/*.yaml')),
    ],
    package_data={package_name: ['sweeps/*.yaml']},
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ACC stack maintainers',
    maintainer_email='acc-maintainers@example.com',
    description=('Studies of the ACC stack without ROS: the offline closed loop, batches, '
                 'scenario sweeps and their falsification, the platoon analysis.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'acc-sweep = acc_studies.sweep:main'
        ],
    },
)
