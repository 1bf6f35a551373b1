"""Shared command-line pieces: the data-directory option, dates, logging, and the guard that turns
a user's error into one line and exit code 2 (``--debug`` or ``$RIDEPOOL_DEBUG=1`` shows the
traceback; a bug always does)."""

from __future__ import annotations

import argparse
import functools
import logging
import os
import sys
from collections.abc import Callable

from ridepool_sumo.errors import InputError, Interrupted
from ridepool_sumo.paths import DATA_ENV

DEBUG_ENV = "RIDEPOOL_DEBUG"
EXIT_INPUT = 2  # argparse's convention for a usage error
EXIT_INTERRUPTED = 130  # 128 + SIGINT, the shell's convention


def guarded(prog: str, on_interrupt: str = "nothing written") -> Callable:
    """Decorate a ``main(argv) -> int``: :class:`InputError` -> one line on stderr and exit 2;
    Ctrl-C -> "interrupted at t=...; <on_interrupt>" and exit 130."""

    def wrap(main: Callable[[list[str] | None], int]) -> Callable[[list[str] | None], int]:
        @functools.wraps(main)
        def inner(argv: list[str] | None = None) -> int:
            args = sys.argv[1:] if argv is None else list(argv)
            debug = "--debug" in args or os.environ.get(DEBUG_ENV, "") not in ("", "0")
            try:
                return main(args)
            except InputError as exc:
                if debug:
                    raise
                print(f"{prog}: error: {' '.join(str(exc).split())}", file=sys.stderr)
                return EXIT_INPUT
            except KeyboardInterrupt as exc:
                if debug:
                    raise
                at = f" at t={_clock(exc.t_s)}" if isinstance(exc, Interrupted) else ""
                print(f"{prog}: interrupted{at}; {on_interrupt}", file=sys.stderr)
                return EXIT_INTERRUPTED

        return inner

    return wrap


def _clock(t_s: float) -> str:
    return f"{int(t_s // 3600):02d}:{int(t_s % 3600 // 60):02d}:{int(t_s % 60):02d}"


def add_debug_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--debug", action="store_true", help=f"show the traceback of an input error (also ${DEBUG_ENV}=1)"
    )


def add_data_dir_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data-dir",
        default=None,
        help=f"input data directory (default: ${DATA_ENV}, else ../shared/data beside the checkout)",
    )


def _whole_number_from(low: int) -> Callable[[str], int]:
    """An argparse type: a whole number >= ``low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    return parse


positive_int = _whole_number_from(1)
"""argparse type: a whole number > 0 (workers, fleets)."""
nonnegative_int = _whole_number_from(0)
"""argparse type: a whole number >= 0 (a seed)."""


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 < value < float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive finite number, got {text}")
    return value


def setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )


def add_config_options(parser: argparse.ArgumentParser, defaults: dict | None = None) -> None:
    """One option per :class:`~ridepool_sumo.run_config.RunConfig` field, from its declaration
    (option, help, default, choices). Values are checked by the config itself, so that a bad one is
    one line naming the option; ``defaults`` overrides the command's defaults."""
    import typing

    from ridepool_sumo.run_config import RunConfig, option_of

    defaults = defaults or {}
    for name, info in RunConfig.model_fields.items():
        default = defaults.get(name, (info.json_schema_extra or {}).get("shown") or info.default)
        shown = "" if default is None or default is ... or default == {} else f" (default {default})"
        choices = typing.get_args(info.annotation) if typing.get_origin(info.annotation) is typing.Literal else ()
        kwargs = {"dest": name, "default": None, "help": (info.description or "") + shown}
        if info.annotation is bool:
            kwargs.update(action="store_const", const=True)
        else:
            kwargs["metavar"] = "{" + ",".join(choices) + "}" if choices else name.upper()
        parser.add_argument(option_of(name), **kwargs)


def config_values(args: argparse.Namespace, defaults: dict | None = None) -> dict:
    """The RunConfig fields given on the command line, over the command's ``defaults``."""
    from ridepool_sumo.run_config import RunConfig

    given = {k: v for k, v in vars(args).items() if k in RunConfig.model_fields and v is not None}
    return {**(defaults or {}), **given}
