from glob import glob

from setuptools import find_packages, setup

package_name = 'vehicle_sim'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/scenarios', glob(package_name + '/scenarios/*.yaml')),
    ],
    package_data={package_name: ['scenarios/*.yaml']},
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ACC stack maintainers',
    maintainer_email='acc-maintainers@example.com',
    description=('Lead and ego longitudinal vehicle simulation driven by scenario files; owns the '
                 'sim clock.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'vehicle_sim = vehicle_sim.node:main'
        ],
    },
)
