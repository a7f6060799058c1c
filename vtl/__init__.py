"""vtl: deep visuo-tactile learning in JAX."""

from vtl import _xla_defaults

_xla_defaults.apply()

__version__ = "0.1.0"
