import os
from glob import glob

from setuptools import find_packages, setup

package_name = "ball_tracker"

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
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="rpgpe maintainers",
    maintainer_email="maintainers@rpgpe.dev",
    description=(
        "Stereo-camera ball tracker: colour detection, triangulation, "
        "ballistic fit, plane crossing."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "tracker_node = ball_tracker.tracker_node:main",
        ],
    },
)
