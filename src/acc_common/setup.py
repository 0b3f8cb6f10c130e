from glob import glob

from setuptools import find_packages, setup

package_name = 'acc_common'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/param_files', glob(package_name + '/param_files/*.yaml')),
    ],
    package_data={package_name: ['param_files/*.yaml']},
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ACC stack maintainers',
    maintainer_email='acc-maintainers@example.com',
    description=('Shared helpers of the ACC stack: parameter declaration from core configs, stamp '
                 'joining, message conversion, QoS.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [

        ],
    },
)
