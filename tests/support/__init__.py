"""Measurement procedures shared by the tests and the scripts in ``benchmarks/``.

``stops``: a full-braking stop of the ego; ``brake_delay``, ``brake_rise`` and
``friction_cases``: the studies whose tables docs/ shows (``python benchmarks/NAME.py`` prints
them) and whose figures the tests check. Imported as ``tests.support`` (``tests/`` is a package, so that its folders
cannot shadow the packages they test).
"""
