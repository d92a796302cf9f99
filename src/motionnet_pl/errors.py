"""User-facing errors and their one line: bad input is ``error: ...`` on stderr and exit 2,
instead of a traceback wall. Errors that are not bad input (bugs) keep their traceback.

``UserError`` is the base of every error that means bad input (a config, a file, a checkpoint, a
tracking store); each family defines its own subclasses (``data.cache.CacheError``,
``checkpoints.loader.CheckpointError``, ...), and ``ConfigError``, which every family raises,
lives here.

Every console script goes through one wrapper: an argparse tool through ``friendly_errors`` on
its ``main`` (and ``ArgumentParser``, whose bad argument is the same one line), a Hydra app
through ``motionnet_pl.apps.run_hydra_app``.

This module is a leaf: it imports nothing of ``motionnet_pl`` (Hydra and OmegaConf only inside
the functions that need them), so every family can import it.
"""

from __future__ import annotations

import argparse
import functools
import sys
from collections.abc import Callable
from typing import Any, NoReturn, TypeVar, overload

EXIT_BAD_INPUT = 2

F = TypeVar("F", bound=Callable[..., Any])


class UserError(Exception):
    """Bad input or config: reported as one line ``error: ...`` and exit 2, no traceback."""


class ConfigError(UserError, ValueError):
    """A composed config that breaks a schema or a rule; the message names the key path."""


def user_error_types() -> tuple[type[BaseException], ...]:
    """Errors that mean bad input or config, reported without a traceback: every
    ``UserError``, and the operating system's refusal of a path the user gave."""
    return (UserError, FileNotFoundError, NotADirectoryError, PermissionError)


def hydra_error_types() -> tuple[type[BaseException], ...]:
    """Hydra's and OmegaConf's errors about a command line or a config (not bugs)."""
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    return (HydraException, OmegaConfBaseException)


def one_line(err: BaseException) -> str:
    """The error's message on one line (Hydra's and OmegaConf's span several)."""
    skip = ("full_key:", "object_type", "reference_type", "Set the environment variable")
    lines = [ln.strip() for ln in str(err).split("Config search path:")[0].splitlines()]
    kept = [ln for ln in lines if ln and not ln.startswith(skip)]
    return "; ".join(kept) or type(err).__name__


def fail(message: str) -> NoReturn:
    """Print ``error: message`` on stderr and exit with ``EXIT_BAD_INPUT``."""
    print(f"error: {message}", file=sys.stderr)
    sys.exit(EXIT_BAD_INPUT)


def in_multirun() -> bool:
    """Whether this code runs as one job of a Hydra multirun."""
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
    except Exception:  # noqa: BLE001 - no Hydra context: not a multirun
        return False


@overload
def friendly_errors(fn: F, /) -> F: ...


@overload
def friendly_errors(*, also: tuple[type[BaseException], ...] = ()) -> Callable[[F], F]: ...


def friendly_errors(
    fn: Callable[..., Any] | None = None, /, *, also: tuple[type[BaseException], ...] = ()
) -> Any:
    """Decorator of an argparse tool's ``main``: a user error prints ``error: ...`` on stderr
    and ``main`` returns ``EXIT_BAD_INPUT`` (the console script exits with it).

    ``@friendly_errors`` catches ``user_error_types()``; ``@friendly_errors(also=(ValueError,))``
    also counts the given types as bad input (a tool whose library code raises them for bad
    arguments). Anything else keeps its traceback.
    """

    def decorate(func: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(func)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            try:
                return func(*args, **kwargs)
            except (*user_error_types(), *also) as err:
                print(f"error: {err}", file=sys.stderr)
                return EXIT_BAD_INPUT

        return wrapper

    return decorate if fn is None else decorate(fn)


class ArgumentParser(argparse.ArgumentParser):
    """argparse for our tools: ``--help`` shows every default; a bad or missing argument is one
    line ``error: ...`` (naming the tool's ``--help``) and exit 2, as ``friendly_errors``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", argparse.ArgumentDefaultsHelpFormatter)
        super().__init__(*args, **kwargs)

    def _add_action(self, action: argparse.Action) -> argparse.Action:
        # An option without help text still shows its default.
        if action.help is None and action.option_strings and action.default is not None:
            action.help = "(default: %(default)s)"
        return super()._add_action(action)

    def error(self, message: str) -> NoReturn:
        fail(f"{self.prog}: {message} (see {self.prog} --help)")
