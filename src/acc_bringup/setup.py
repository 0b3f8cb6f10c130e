from setuptools import find_packages, setup

package_name = 'acc_bringup'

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
    description=('Starts the ACC graph in lockstep (a drive or a platoon), records it, summarises '
                 'it, and re-runs a recording with other parameters (what-if).'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'acc-run = acc_bringup.run:main',
            'recorder = acc_bringup.recorder:main',
            'acc-whatif = acc_bringup.whatif:main',
            'acc-live = acc_bringup.live:main'
        ],
    },
)
