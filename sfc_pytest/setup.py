"""The pytest plugin of sfc, installed into sfc's venv by scripts/setup.sh (``pip install -e``): its
``pytest11`` entry point makes the fixtures sfc_graph and sfc_plant available to every pytest run
in that environment, a user's own repository included (docs/controllers.md). It runs on the
experiment layer (sfc_experiments) and the ROS packages of the workspace, which scripts/env.sh
puts on the path."""
from setuptools import setup

setup(
    name="sfc-pytest",
    version="0.1.0",
    description="pytest fixtures for topic-level tests against the sfc plant graph",
    packages=["sfc_pytest"],
    install_requires=[],
    entry_points={"pytest11": ["sfc = sfc_pytest.plugin"]},
)
