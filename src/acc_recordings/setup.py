from setuptools import find_packages, setup

package_name = 'acc_recordings'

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
    description=("The ACC stack's recordings: the MCAP writer, reading back, recovery, replay, "
                 'analysis.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'acc-bag-recover = acc_recordings.recover:main',
            'acc-analyze = acc_recordings.analyze:main',
            'acc-replay = acc_recordings.replay:main'
        ],
    },
)
