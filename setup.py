"""ament_python package that also installs with pip into a venv."""

from glob import glob

from setuptools import find_packages, setup

package_name = "quasirigid_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*", "benchmarks"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", sorted(glob("config/*.yaml"))),
    ],
    install_requires=["setuptools", "numpy", "scipy", "numba", "PyYAML", "matplotlib"],
    extras_require={
        "telemetry": ["mcap", "mcap-ros2-support", "rerun-sdk==0.41.*"],
        "sweep": ["dask[distributed]", "xarray", "zarr"],
        "ros-wheels": ["ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces"],
        "test": ["pytest", "hypothesis", "mujoco", "rosbags"],
    },
    zip_safe=True,
    maintainer="quasirigid_sim developers",
    maintainer_email="dev@quasirigid.invalid",
    description="Dissipative Euler equations of a quasi-rigid free body: "
    "Dzhanibekov flips and precession relaxation, as a ROS 2 node.",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "quasirigid-sim = quasirigid_sim._entry:quasirigid_sim",
            "sim_node = quasirigid_sim._entry:sim_node",
            "recorder_node = quasirigid_sim._entry:recorder_node",
        ],
    },
)
