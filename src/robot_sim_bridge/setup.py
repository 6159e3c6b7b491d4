import os
from glob import glob

from setuptools import find_packages, setup

package_name = "robot_sim_bridge"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["models/*.xml", "config/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        (os.path.join("share", package_name, "launch"), glob("launch/*.launch.xml")),
        (os.path.join("share", package_name, "config"), glob(package_name + "/config/*.yaml")),
        (os.path.join("share", package_name, "models"), glob(package_name + "/models/*.xml")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="rpgpe maintainers",
    maintainer_email="maintainers@rpgpe.dev",
    description=(
        "Simulated CB-i upper body in MuJoCo with its 500 Hz joint PD controller, "
        "PS Move and stereo cameras."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "sim_node = robot_sim_bridge.sim_node:main",
        ],
    },
)
