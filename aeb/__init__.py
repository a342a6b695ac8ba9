"""Hierarchical AEB (Gounis & Bassiliades): plant, controllers and the compiled ego kernel.

The compiled functions are cached on disk in a folder per version of this package's
sources (:mod:`aeb.kernel_cache`), so that an edit of one block recompiles every kernel
that calls it. Importing the package has no side effects.
"""
