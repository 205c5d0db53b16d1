"""advo: metric-scale monocular visual odometry from raw RGB video (Godard depth + AD-VO)."""
import re
from pathlib import Path

from setuptools import find_packages, setup

HERE = Path(__file__).parent
TOPS = ("pipeline", "depth", "vo")
VERSION = re.search(r'__version__ = "([^"]+)"', (HERE / "pipeline" / "__init__.py").read_text()).group(1)

setup(
    name="advo",
    version=VERSION,
    description="Monocular RGB video to metric-scale trajectory and coloured point cloud (Monodepth + AD-VO)",
    long_description=(HERE / "README.md").read_text(),
    long_description_content_type="text/markdown",
    license="MIT",
    python_requires=">=3.11",
    # One namespace: the repository's folders pipeline/, depth/ and vo/ install as advo.pipeline, advo.depth
    # and advo.vo (`advo` itself is a namespace package), so nothing else lands at the top of site-packages.
    packages=[f"advo.{name}" for name in find_packages(include=[f"{top}{tail}" for top in TOPS for tail in ("", ".*")])],
    package_dir={f"advo.{top}": top for top in TOPS},
    package_data={"advo.vo": ["configs/*.yaml"], "advo.depth": ["configs/*.yaml"],
                  "advo.pipeline": ["weights/*.pt", "weights/*.json"]},
    include_package_data=True,
    install_requires=[
        "torch>=2.1,<3",
        "opencv-python-headless>=4.8",
        "kornia>=0.7",
        "numpy>=1.24",
        "pykitti>=0.3",
        "open3d>=0.17",
        "tqdm>=4.60",
        "matplotlib>=3.6",
        "pyyaml>=6.0",
        "openvino>=2024.0",  # the depth net in int8 (advo.depth.quantize): auto's on VNNI, AMX or AVX2 CPUs
    ],
    extras_require={
        "dev": ["pytest>=7.0", "pytest-timeout>=2.1"],
        "tensorboard": ["tensorboard>=2.10"],
    },
    entry_points={"console_scripts": ["advo = advo.pipeline.cli:console"]},
)
