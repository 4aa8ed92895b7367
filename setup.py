"""ament_python package brain_motion_node (also pip-installable into a plain venv)."""

import hashlib
import os
import sys
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup
from setuptools.command.build_ext import build_ext as _build_ext

package_name = "brain_motion_node"


_KERNELS_HASH = [""]


class build_ext(_build_ext):
    """build_ext that writes ``core/_ckernels.sha256`` only after ``_ckernels`` was built."""

    def build_extension(self, ext):
        is_kernels = ext.name.endswith("._ckernels")
        # beside the extension being built (the source tree in place, else the build
        # directory that is installed); the source tree's own is removed either way, so a
        # _ckernels left there by an earlier build is never taken for this source
        stamp = Path(self.get_ext_fullpath(ext.name)).resolve().parent / "_ckernels.sha256"
        source_stamp = Path(__file__).resolve().parent / package_name / "core" / "_ckernels.sha256"
        if is_kernels:
            stamp.unlink(missing_ok=True)
            source_stamp.unlink(missing_ok=True)
        super().build_extension(ext)  # raises on failure (setuptools skips an optional one)
        if is_kernels and _KERNELS_HASH[0]:
            stamp.parent.mkdir(parents=True, exist_ok=True)
            stamp.write_text(_KERNELS_HASH[0])
            if self.inplace or getattr(self, "editable_mode", False):
                # an editable install copies the built extension into the source tree
                source_stamp.write_text(_KERNELS_HASH[0])

    def copy_extensions_to_source(self):
        # build_ext --inplace builds in build_lib, then copies the extension: the hash too
        super().copy_extensions_to_source()
        built = Path(self.build_lib) / package_name / "core" / "_ckernels.sha256"
        if built.exists():
            (Path(__file__).resolve().parent / package_name / "core" / "_ckernels.sha256"
             ).write_text(built.read_text())


def compiled_kernels():
    """The Cython build of brain_motion_node/core/kernels.py, if Cython is there (optional).

    Without Cython (or with BRAIN_MOTION_PURE_PYTHON=1) the package is pure Python and
    gives the same numbers, slower (docs/performance.md). The source hash written beside
    the extension lets kernels.py refuse a build made from an older source.
    """
    if os.environ.get("BRAIN_MOTION_PURE_PYTHON", "") not in ("", "0"):
        return []
    try:
        from Cython.Build import cythonize
    except ImportError:
        return []
    from setuptools import Extension

    here = Path(__file__).resolve().parent
    source = (here / package_name / "core" / "kernels.py").read_bytes()
    text = source.decode("utf-8")
    begin = text.index("# BEGIN python-imports")
    end = text.index("# END python-imports")
    # the compiled build: kernels.py with its imports swapped for Cython's and libm's
    build_src = here / "build" / "cython" / package_name / "core" / "_ckernels.py"
    build_src.parent.mkdir(parents=True, exist_ok=True)
    generated = (text[:begin] + "import cython\n"
                 "from cython.cimports.libc.math import ceil, cos, exp, log, sin, sqrt\n"
                 "from cython.cimports.libc.math import round as c_round\n"
                 "from cython.cimports.libc.string import memcmp, memcpy\n" + text[end:])
    if not build_src.exists() or build_src.read_text() != generated:
        build_src.write_text(generated)
    # the hash is written once the extension is built (build_ext below): a failed build
    # leaves no hash, so an older _ckernels beside it is never taken for this source
    _KERNELS_HASH[0] = hashlib.sha256(source).hexdigest() + "  kernels.py\n"
    ext = Extension(
        package_name + ".core._ckernels",
        [os.path.relpath(build_src, here)],
        # no fused multiply-add: the compiled build must round exactly as Python does;
        # no debug information (Python's flags ask for -g): the 3.5 MB of generated C
        # compiles in 26 s instead of 38 s here, at every set-up and colcon build
        extra_compile_args=["-O2", "-ffp-contract=off", "-g0"],
        optional=True,  # a failed compile leaves the Python build in use
    )
    try:
        built = cythonize([ext], language_level=3, quiet=True)
    except Exception as exc:  # a Cython error must not fail the install: Python build
        print(f"brain_motion_node: kernels not compiled ({exc}); the Python build runs",
              file=sys.stderr)
        return []
    for e in built:
        e.optional = True  # cythonize's copies drop it: a failed C compile must not fail setup
    return built

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(include=[package_name, package_name + ".*"]),
    package_data={package_name: ["msgdefs/*.msg", "params/*.yaml", "config/*.xml",
                                 "core/_ckernels.sha256"]},
    ext_modules=compiled_kernels(),
    cmdclass={"build_ext": build_ext},
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/config", glob("config/*.yaml") + glob("config/*.json")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="brain_motion developers",
    maintainer_email="dev@brain-motion.local",
    description="Online brain-motion estimation and injury risk from a skull-mounted IMU.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "brain_motion_node = brain_motion_node.ros.node:main",
            "brain_motion_lifecycle_node = brain_motion_node.ros.lifecycle_node:main",
            "brain-motion = brain_motion_node.cli:main",
        ],
    },
)
