"""Build script for the one compiled part, ``cosim.batch._slot_calls`` (everything else is in pyproject.toml).

``cosim/batch/_slot_calls.cpp`` makes the per-slot libsumo calls of a lead-vehicle batch from
C++ (see its header). It is optional: without a C++ compiler the install goes on and
:mod:`cosim.batch.shared_roads` uses its Python loops (same outcomes, slower).
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "cosim.batch._slot_calls",
            ["cosim/batch/_slot_calls.cpp"],
            language="c++",
            extra_compile_args=["-std=c++17", "-O2"],
            libraries=["dl"],
            optional=True,
        )
    ]
)
