"""vtl: deep visuo-tactile learning in JAX."""

__version__ = "0.1.0"
