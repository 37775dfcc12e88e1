"""The typer app, exit codes, and the one place domain errors become messages."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from etouch_tools import __version__
from etouch_tools.errors import EtouchError

# Exit codes (documented in the README).
EXIT_OK = 0
EXIT_BAD_INPUT = 1  # a file, model or device could not be used; one line says why
EXIT_USAGE = 2  # wrong command-line usage (typer/click's own code)
EXIT_DATA_LOST = 3  # finished, but some data were missing or damaged (as `mcap recover`)
EXIT_INTERRUPTED = 130  # Ctrl-C before anything could be saved

app = typer.Typer(
    name="etouch-tools",
    help="Record, synthesize, classify (SNN) and view emotion-aware touch sessions from robot e-skin.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
)

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])


def guarded(fn: F) -> F:
    """Turn domain errors into one line on stderr and their exit code; never a traceback."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except EtouchError as exc:
            fail(str(exc), code=exc.exit_code)
        except OSError as exc:
            fail(f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": "), code=EXIT_BAD_INPUT)

    return wrapper  # type: ignore[return-value]


def fail(message: str, *, code: int = EXIT_BAD_INPUT) -> None:
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)  # "[fleet]" is text
    raise typer.Exit(code)


def warn(message: str) -> None:
    err_console.print(f"[yellow]warning:[/] {escape(message)}", highlight=False, soft_wrap=True)


def _version_callback(value: bool) -> None:
    if value:
        print(f"etouch-tools {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version_callback, is_eager=True, help="Print the version and exit."),
    max_chunk_mib: float = typer.Option(None, "--max-chunk-mib", show_default=False,
                                        help="Largest MCAP chunk any command decompresses, in MiB (default 256, or ETOUCH_MAX_CHUNK_MIB); a bigger one is damage (exit 3)."),
) -> None:
    """Record, synthesize, classify (SNN) and view emotion-aware touch sessions from robot e-skin."""
    if max_chunk_mib is not None:
        from etouch_tools.session import limits

        try:
            limits.set_mib("chunk", max_chunk_mib)
        except EtouchError as exc:
            fail(str(exc), code=EXIT_USAGE)


def is_interactive() -> bool:
    return sys.stderr.isatty()
