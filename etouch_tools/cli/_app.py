"""The typer app, exit codes, and the one place domain errors become messages."""

from __future__ import annotations

import functools
import math
import re
import sys
from collections.abc import Callable
from typing import Any, NoReturn, TypeVar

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
EXIT_INTERRUPTED = 130  # Ctrl-C: nothing half-written is left (an interrupted train has saved its best model so far)

app = typer.Typer(
    name="etouch-tools",
    help="Record, synthesize, classify (SNN) and view emotion-aware touch sessions from robot e-skin.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",  # not "rich": its markup eats "[fleet]" in help text
)

console = Console(emoji=False)  # ":smile:" in a file name is text
err_console = Console(stderr=True, emoji=False)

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


MESSAGE_MAX_CHARS = 4000  # an error or warning line quoting a file is bounded (a 10 MB label is not echoed)


def printable(text: object, *, newlines: bool = True, max_chars: int | None = None) -> str:
    """Text (from files too) as the console may show it: rich markup escaped ("[robot]" in a path is
    text), control characters and bidi overrides escaped as \\xNN / \\uNNNN (an escape sequence in
    metadata must not retitle or clear the terminal). `newlines`: keep line breaks and tabs.
    `max_chars`: longer text is cut there, saying how much was left out."""
    text = str(text)
    if max_chars is not None and len(text) > max_chars:
        text = f"{text[:max_chars]}... ({len(text) - max_chars} more characters)"
    keep = "\n\t" if newlines else ""
    return escape(_CONTROL.sub(lambda m: m.group() if m.group() in keep else _escaped(m.group()), text))


_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u200b-\u200f\u202a-\u202e\u2066-\u2069]")


def _escaped(char: str) -> str:
    code = ord(char)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def error(message: str) -> None:
    """The one error line: every "error:" the CLI prints goes through here (escaped, one style)."""
    err_console.print(f"[bold red]error:[/] {printable(message, max_chars=MESSAGE_MAX_CHARS)}", highlight=False, soft_wrap=True)


def fail(message: str, *, code: int = EXIT_BAD_INPUT) -> NoReturn:
    error(message)
    raise typer.Exit(code)


def warn(message: str) -> None:
    err_console.print(f"[yellow]warning:[/] {printable(message, max_chars=MESSAGE_MAX_CHARS)}", highlight=False, soft_wrap=True)


def bad_value(message: str, ctx: typer.Context, param: typer.CallbackParam) -> typer.BadParameter:
    """A usage error (exit 2) naming the option a callback checks."""
    # typer types BadParameter's `param` as its own parameter class; a callback is handed click's
    return typer.BadParameter(message, ctx=ctx, param=param)  # type: ignore[arg-type]


def positive_number(ctx: typer.Context, param: typer.CallbackParam, value: float | None) -> float | None:
    """Option callback: a number > 0, else a usage error (exit 2) naming the option."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise bad_value(f"must be a positive number; got {value:g}", ctx, param)
    return value


def grid_text(ctx: typer.Context, param: typer.CallbackParam, value: str | None) -> str | None:
    """Option callback: ROWSxCOLS with both at least 1, else a usage error (exit 2)."""
    from etouch_tools.ingest import parse_grid

    if value is not None:
        try:
            parse_grid(value)
        except EtouchError as exc:
            raise bad_value(str(exc), ctx, param) from None
    return value


def one_of(*choices: str) -> Callable[[typer.Context, typer.CallbackParam, str | None], str | None]:
    """Option callback: one of `choices`, else a usage error (exit 2) listing them."""

    def check(ctx: typer.Context, param: typer.CallbackParam, value: str | None) -> str | None:
        if value is not None and value not in choices:
            raise bad_value(f"{value!r} is not one of {', '.join(choices)}", ctx, param)
        return value

    return check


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


def bind_address(ctx: typer.Context, param: typer.CallbackParam, value: str) -> str:
    """Option callback for --bind: an IP address (or localhost), else a usage error (exit 2)."""
    from etouch_tools.netbind import check_bind

    try:
        return check_bind(value)
    except EtouchError as exc:
        raise bad_value(str(exc).split(": ", 1)[1], ctx, param) from None
