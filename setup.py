"""ament_python package: `colcon build` puts the executables in lib/cell_mapping_control/
(where `ros2 run` looks); `pip install` puts them on the venv's PATH."""

from glob import glob
from os.path import isfile

from setuptools import find_packages, setup

PACKAGE = "cell_mapping_control"

# executable name → module:function. One table serves colcon and pip alike.
EXECUTABLES = {
    "compile_tables": "cell_controller.offline.compile:main",
    "paper_check": "cell_tables.paper:main",
    "benchmark": "cell_controller.offline.benchmark:main",
    "sim_plant": "sim_plant.plant:main",
    "cell_controller": "cell_controller.nodes.cell_controller:main",
    "fine_motion": "cell_controller.nodes.fine_motion:main",
    "task_planner": "cell_controller.nodes.task_planner:main",
    "bringup": "sim_plant.bringup:main",
    "recorder": "cell_controller.recording.recorder:main",
    "recover_mcap": "cell_controller.recording.recorder:recover_main",
    "replay": "cell_controller.recording.replay:main",
    "analyse_run": "cell_controller.offline.analysis:main",
    "resimulate": "cell_controller.offline.resimulate:main",
    "soak": "sim_plant.soak:main",
    "export_c": "cell_controller.offline.export_c:main",
    "c_benchmark": "cell_controller.offline.c_benchmark:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    # The C runtime's hand-written sources, which export_c copies and the node's backend c
    # compiles: installed with the package (colcon and pip alike).
    package_data={"cell_controller.c_runtime": ["*.c", "*.h", "*.cpp"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        # Each config folder's files (robots/: the URDFs; robots/ur5/: vendored, with licence).
        *((f"share/{PACKAGE}/{folder}", [f for f in glob(f"{folder}/*") if isfile(f)])
          for folder in ("config", "config/paper", "config/robots", "config/robots/ur5")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="cell_mapping_control maintainers",
    maintainer_email="maintainers@cell-mapping-control.dev",
    description="Time-optimal gross-motion control by cell-to-cell mapping (ROS 2 Jazzy)",
    license="Apache-2.0",
    entry_points={"console_scripts": [f"{name} = {target}"
                                      for name, target in EXECUTABLES.items()]},
)
