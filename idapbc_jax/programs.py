"""Traced programs kept between processes (expert tier): :func:`cached_jit` is ``jax.jit``
whose lowered program a second process loads instead of tracing again, in the folder of
:func:`use_program_cache` (the command line's, beside its compilation cache).
"""

from ._programs import cached_jit as cached_jit
from ._programs import program_cache_dir as program_cache_dir
from ._programs import use_program_cache as use_program_cache
