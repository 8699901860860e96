"""Setup for the riss_kfpci ament_python package."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'riss_kfpci'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={PACKAGE: ['params.yaml', 'params/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml', f'{PACKAGE}/params.yaml']),
        (f'share/{PACKAGE}/params', glob(f'{PACKAGE}/params/*.yaml')),
        (f'share/{PACKAGE}/launch', glob('launch/*.launch.py')),
        (f'share/{PACKAGE}/bags', glob('bags/*.md')),
        (f'share/{PACKAGE}/bags/sim_urban', glob('bags/sim_urban/*')),
    ],
    # Minimums: what Ubuntu 24.04 (ROS 2 Jazzy) ships; constraints.txt pins the tested set.
    install_requires=['setuptools', 'numpy>=1.26', 'scipy>=1.11', 'rosbags>=0.10',
                      'matplotlib>=3.6', 'pyyaml>=6.0', 'zstandard>=0.22'],
    # mcap: the official MCAP reader checks the files written here (tests only).
    extras_require={'test': ['pytest>=7.4', 'colcon-common-extensions', 'ruff', 'mypy',
                             'types-PyYAML', 'mcap>=1.1']},
    zip_safe=True,
    maintainer='riss_kfpci developers',
    maintainer_email='dev@riss-kfpci.invalid',
    description='RISS/GPS Kalman filter with Parallel Cascade Identification of azimuth error',
    license='MIT',
    entry_points={
        'console_scripts': [
            f'riss_kfpci_replay = {PACKAGE}.cli.replay:main',
            f'riss_kfpci_evaluate = {PACKAGE}.cli.evaluate:main',
            f'riss_kfpci_calibrate = {PACKAGE}.cli.calibrate:main',
            f'riss_kfpci_import_navinst = {PACKAGE}.cli.import_navinst:main',
            f'riss_kfpci_simulate = {PACKAGE}.cli.simulate:main',
            f'riss_kfpci_node = {PACKAGE}.ros.node:main',
            f'riss_kfpci_play = {PACKAGE}.ros.player:main',
            f'riss_kfpci_record = {PACKAGE}.ros.recorder:main',
        ],
    },
)
