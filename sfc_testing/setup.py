"""Build script for the sfc_testing ament_python package."""
import os
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "sfc_testing"


def data_dir(sub):
    """Install every file of a source sub-directory under share/<package>/<sub>."""
    files = [f for f in glob(os.path.join(sub, "**", "*"), recursive=True)
             if os.path.isfile(f) and not os.path.basename(f).startswith(".")]
    out = {}
    for f in files:
        out.setdefault(os.path.join("share", PACKAGE, os.path.dirname(f)), []).append(f)
    return list(out.items())


data_files = [
    ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
    ("share/" + PACKAGE, ["package.xml"]),
]
for sub in []:
    data_files += data_dir(sub)

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "tests"]),
    data_files=data_files,
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="sfc developers",
    maintainer_email="sfc@example.com",
    description="Test and benchmark support processes of sfc (responder, demo publisher, reference bag)",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "responder = sfc_testing.responder:main",
            "demo_publisher = sfc_testing.demo_publisher:main",
            "make_reference = sfc_testing.make_reference:main",
            "rogue_publisher = sfc_testing.rogue_publisher:main",
            "faulty_controller = sfc_testing.faulty_controller:main",
        ],
    },
)
