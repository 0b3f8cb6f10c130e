from setuptools import find_packages, setup

package_name = 'rls_monitor'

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
    description=('Normalized exponentially weighted RLS estimator of powertrain gain, road load '
                 'and mass.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'rls_monitor = rls_monitor.node:main'
        ],
    },
)
