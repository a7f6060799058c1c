"""vtl: deep visuo-tactile learning in JAX.

Importing vtl changes no process settings: entry points apply them through
`vtl.runtime.setup`.
"""

__version__ = "0.2.0"
