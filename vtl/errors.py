"""Errors a user can act on, and how the commands report them.

A `UserError`'s message says what was wrong and what to do; the commands
(`python -m vtl.main`, `vtl.evaluate`, `vtl.predict`) print it in one line,
without a traceback, and exit 1. Anything else is a bug and keeps its
traceback; ``--debug`` shows the traceback of a user error too.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator


class UserError(Exception):
  """Bad input or a state of the run the user must change; not a bug."""


class ConfigError(UserError, ValueError):
  """A config field out of its range, or fields that disagree."""


class UsageError(UserError, ValueError):
  """A command's or function's argument out of its range."""


def one_line(text: str, limit: int = 300) -> str:
  """`text` on one line, at most `limit` characters."""
  flat = " ".join(str(text).split())
  return flat if len(flat) <= limit else flat[:limit - 3] + "..."


@contextlib.contextmanager
def reported(prog: str, debug: bool = False) -> Iterator[None]:
  """Turns a `UserError` raised inside into ``prog: error: MESSAGE`` on
  stderr and exit code 1 (re-raised when `debug`); Ctrl-C exits 130."""
  try:
    yield
  except UserError as error:
    if debug:
      raise
    print(f"{prog}: error: {error}", file=sys.stderr)
    raise SystemExit(1) from None
  except KeyboardInterrupt:
    if debug:
      raise
    raise SystemExit(130) from None
