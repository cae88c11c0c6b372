"""Builds the compiled kernels — ``wbc.ik._ik_kernel`` (the IK), ``wbc.control._torque_kernel`` (the
torque law), ``wbc.control._cycle_kernel`` (the slave's whole cycle, over those two and ruckig's C++),
``wbc.link._packet_kernel`` (the link's codec) and ``retarget._retarget_kernel`` (the sample gate and the
pose map) — against the C++ headers and libraries that the Pinocchio, coal,
proxsuite and Eigen wheels install under their cmeel prefix.
``robots.numerics._mat3_kernel`` binds ``robots/numerics/mat3.hpp`` as it is, for tests/test_mat3.py, and
checks and stores a frame task's target (``store_pose``).

Everything else about the package is in pyproject.toml. Build with the runtime wheels installed (the
Makefile runs ``pip install --no-build-isolation``) so that the kernels link the very libraries Python
loads; their run path points at them both relative to an installed package and absolutely.
"""

from importlib.util import find_spec
from pathlib import Path

from pybind11.setup_helpers import Pybind11Extension, build_ext
from setuptools import setup

# Found, not imported (its Python module may not load before the whole venv is installed):
# pinocchio/__init__.py lives in <prefix>/lib/python3.X/site-packages/pinocchio/.
spec = find_spec("pinocchio")
if spec is None or spec.origin is None:
    raise RuntimeError("the Pinocchio wheel is needed to build the IK kernel: pip install pin==3.8.0")
PREFIX = Path(spec.origin).resolve().parents[4]
if not (PREFIX / "include" / "pinocchio").is_dir() or not (PREFIX / "include" / "eigen3").is_dir():
    raise RuntimeError(f"Pinocchio and Eigen headers not found under {PREFIX}: pip install pin cmeel-eigen")


#: ruckig's C++ (MIT, its LICENSE beside it), the very library the ruckig wheel binds, at the wheel's version:
#: the compiled cycle's brake. Only its cloud client is left out.
RUCKIG = Path("third_party/ruckig")
IK_HEADERS = ("wbc/ik/ik_kernel.hpp", "wbc/ik/box_qp.hpp")
TORQUE_HEADERS = ("wbc/control/torque_kernel.hpp",)
RETARGET_HEADERS = ("retarget/retarget.hpp", "robots/numerics/mat3.hpp")
CYCLE_HEADERS = tuple(str(path) for path in sorted(Path("wbc/control/cycle").glob("*.hpp")))


def kernel(
    name: str, libraries: list[str], headers: tuple[str, ...] = (), sources: tuple[str, ...] = ()
) -> Pybind11Extension:
    """The extension ``name`` (``package._kernel``) from its ``.cpp`` and ``sources``, linked to
    ``libraries`` of the cmeel prefix, including the project's ``headers`` (paths from the project root:
    rebuilt when they change, and shipped in an sdist)."""
    return Pybind11Extension(
        name,
        [name.replace(".", "/") + ".cpp", *sources],
        include_dirs=[".", str(RUCKIG / "include")],
        depends=list(headers),
        cxx_std=17,
        define_macros=[
            ("NDEBUG", None),
            # The definitions the wheels' CMake targets export (pinocchio, coal).
            ("PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION", None),
            ("PINOCCHIO_WITH_HPP_FCL", None),
            ("BOOST_MPL_LIMIT_LIST_SIZE", "30"),
            ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
            ("COAL_BACKWARD_COMPATIBILITY_WITH_HPP_FCL", None),
        ],
        # -isystem: the dependencies' own warnings are not ours. No -march: the wheels' libraries are built
        # for baseline x86-64, and Eigen objects crossing into them must have the same alignment.
        extra_compile_args=["-O3", *(f"-isystem{PREFIX / path}" for path in ("include", "include/eigen3"))],
        library_dirs=[str(PREFIX / "lib")],
        libraries=libraries,
        runtime_library_dirs=["$ORIGIN/../cmeel.prefix/lib", str(PREFIX / "lib")],
    )


setup(
    ext_modules=[
        kernel(
            "wbc.ik._ik_kernel",
            ["pinocchio_default", "pinocchio_collision", "coal", "boost_serialization"],
            headers=IK_HEADERS,
        ),
        kernel(
            "wbc.control._torque_kernel", ["pinocchio_default", "boost_serialization"], headers=TORQUE_HEADERS
        ),
        kernel(
            "wbc.control._cycle_kernel",
            ["pinocchio_default", "pinocchio_collision", "coal", "boost_serialization"],
            headers=IK_HEADERS + TORQUE_HEADERS + RETARGET_HEADERS + CYCLE_HEADERS,
            sources=tuple(str(path) for path in sorted((RUCKIG / "src").glob("*.cpp"))),
        ),
        kernel("wbc.link._packet_kernel", [], headers=("robots/numerics/mat3.hpp",)),
        kernel("retarget._retarget_kernel", [], headers=RETARGET_HEADERS),
        kernel("robots.numerics._mat3_kernel", [], headers=("robots/numerics/mat3.hpp",)),
    ],
    cmdclass={"build_ext": build_ext},
)
