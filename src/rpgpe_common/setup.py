from setuptools import find_packages, setup

package_name = "rpgpe_common"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="rpgpe maintainers",
    maintainer_email="maintainers@rpgpe.dev",
    description=(
        "What the project's ROS nodes share: read-only parameters described by their "
        "params file, the latched drop counter, the liveliness heartbeat and main()."
    ),
    license="Apache-2.0",
)
