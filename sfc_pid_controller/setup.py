"""Build script of the sfc_pid_controller ament_python package."""
from setuptools import find_packages, setup

PACKAGE = "sfc_pid_controller"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        # the package's own files also under share/: `sfc new-controller` copies them
        ("share/" + PACKAGE, ["package.xml", "setup.py", "setup.cfg"]),
        ("share/" + PACKAGE + "/resource", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE + "/" + PACKAGE, [PACKAGE + "/__init__.py", PACKAGE + "/pid_controller.py"]),
        ("share/" + PACKAGE + "/test", ["test/test_pid.py"]),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="sfc developers",
    maintainer_email="sfc@example.com",
    description="An example controller for the sfc loop: a PI controller on d90",
    license="Apache-2.0",
    entry_points={"console_scripts": ["pid_controller = sfc_pid_controller.pid_controller:main"]},
)
