from glob import glob
import os

from setuptools import find_packages, setup

package_name = 'poem_ros'

setup(
    name=package_name,
    version='0.1.0',
    description='Learn robot control policies from rosbag2 bags with POEM.',
    license='Apache-2.0',
    maintainer='poem_ros maintainers',
    maintainer_email='maintainers@example.com',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={package_name: ['envs/models/*.xml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'), sorted(glob('config/*.yaml'))),
        (os.path.join('share', package_name, 'launch'), sorted(glob('launch/*.launch.py'))),
    ],
    python_requires='>=3.10',
    # Ranges, not pins: requirements.txt holds the exact versions CI installs.
    # gymnasium stays >=1.0 (not higher) because d3rlpy==2.8.1 pins gymnasium==1.0.0.
    install_requires=[
        'setuptools',
        'numpy>=1.24',
        'scipy>=1.10',
        'scikit-learn>=1.3',
        'torch>=2.4',
        'rosbags>=0.11.9,<0.12',
        'gymnasium>=1.0',
        'matplotlib>=3.7',
        'tqdm>=4.60',
        'PyYAML>=6',
        'tensorboard>=2.14',
        # every run's actor.onnx and the policy server's default backend (also the extra 'onnx')
        'onnx>=1.17',
        'onnxruntime>=1.20',
        'onnxscript>=0.5',
        # the bags' cache of aligned transitions (poem_ros/bags/cache.py)
        'pyarrow>=14',
    ],
    extras_require={
        'test': [
            'pytest',
            'flake8>=7',
            'flake8-builtins',
            'flake8-comprehensions',
            'flake8-docstrings',
            'flake8-import-order',
            'flake8-quotes',
            'pydocstyle',
        ],
        'baselines': ['d3rlpy==2.8.1'],
        'mujoco': ['mujoco>=3.2'],
        'scale': ['ray[tune]>=2.40'],
        'minari': ['minari[hdf5]>=0.5'],
        # every run's actor.onnx: torch.onnx's exporter (onnxscript), onnx, onnxruntime to run it;
        # in install_requires too, kept as an extra: the rosdep-less pip half of a colcon install
        'onnx': ['onnx>=1.17', 'onnxruntime>=1.20', 'onnxscript>=0.5'],
    },
    zip_safe=True,
    entry_points={
        'console_scripts': [
            'poem = poem_ros.cli.main:main',
            'sim = poem_ros.nodes.sim:main',
            'behaviour = poem_ros.nodes.behaviour:main',
            'recorder = poem_ros.nodes.recorder:main',
            'learner = poem_ros.nodes.learner:main',
            'policy_server = poem_ros.nodes.policy_server:main',
            'shadow_check = poem_ros.nodes.shadow_check:main',
            'teleop = poem_ros.nodes.teleop:main',
        ],
    },
)
