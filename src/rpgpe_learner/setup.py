import os
from glob import glob

from setuptools import find_packages, setup

package_name = "rpgpe_learner"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    package_data={package_name: ["models/*.xml", "config/*.yaml", "config/*.xml", "config/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        (os.path.join("share", package_name, "launch"), glob("launch/*.launch.xml")),
        (
            os.path.join("share", package_name, "config"),
            glob(package_name + "/config/*.yaml")
            + glob(package_name + "/config/*.xml")
            + glob(package_name + "/config/*.json"),
        ),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="rpgpe maintainers",
    maintainer_email="maintainers@rpgpe.dev",
    description=(
        "Recursive importance-weighted PGPE learner (R-IW-PGPE), its policies, "
        "runtime, ROS learner node and experiments."
    ),
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "rpgpe = rpgpe_learner.cli:main",
            "learner_node = rpgpe_learner.ros.learner_node:main",
            "episode_player = rpgpe_learner.ros.player:main",
        ],
    },
)
