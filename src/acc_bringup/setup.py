from glob import glob

from setuptools import find_packages, setup

package_name = 'acc_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob(package_name + '/config/*.yaml')),
        ('share/' + package_name + '/sweeps', glob(package_name + '/sweeps/*.yaml')),
    ],
    package_data={package_name: ['config/*.yaml', 'sweeps/*.yaml']},
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ACC stack maintainers',
    maintainer_email='acc-maintainers@example.com',
    description='Entry script that starts the ACC graph in lockstep and summarises the run.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'acc-run = acc_bringup.run:main',
            'recorder = acc_bringup.recorder:main',
            'acc-bag-recover = acc_bringup.recover:main',
            'acc-analyze = acc_bringup.analyze:main',
            'acc-whatif = acc_bringup.whatif:main',
            'acc-replay = acc_bringup.replay:main',
            'acc-sweep = acc_bringup.sweep:main'
        ],
    },
)
