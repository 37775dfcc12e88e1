"""Every command in the docs is run by a test or a script.

The convention (README.md and every `docs/*.md`): a ```bash (or ```python) block is preceded, on
the line right before its opening fence, by one of

- `<!-- docs: run -->` (or `<!-- docs: run; needs ../shared/data/SUBPATH -->` for a block that reads
  the shared data: the page's blocks skip where it is absent, and fail under
  `ETOUCH_REQUIRE_SHARED_DATA=1`, as CI runs): the block is run here, bash blocks with bash and python blocks with this
  venv's python, all `run` blocks of one page in order in one fresh temporary directory, with
  `etouch-tools` on PATH and the env vars `SHARED_DATA` (the absolute path of `shared/data`) and
  `REPO` (the repo root); each must exit 0;
- `<!-- docs: covered-by tests/FILE.py::TEST -->`: for commands that need a device, a GUI or minutes
  of work: the test function exists, its source names every `etouch-tools` subcommand and every
  `--option` of the block, and it passes (earlier in the same run, or run on its own then).

A command block with neither marker fails (page and line named). Other fences (a wire format, a
plain text table) are not commands and are left alone.
"""

from __future__ import annotations

import ast
import functools
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import typer

from etouch_tools.cli import app

from conftest import REQUIRE_SHARED_DATA, SHARED_DATA, outcome_in_this_session

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
SHELL = {"bash", "sh", "shell", "console"}
PYTHON = {"python", "py"}
RUN = "<!-- docs: run -->"
RUN_NEEDING = re.compile(r"<!-- docs: run; needs \.\./shared/data/(\S+) -->")
COVERED = re.compile(r"<!-- docs: covered-by (\S+?)::(\S+) -->")
BLOCK_TIMEOUT_S = 180


@dataclass(frozen=True)
class Block:
    page: Path
    line: int  # 1-based line of the opening fence
    lang: str
    marker: str  # the line right before the opening fence, stripped
    body: str

    @property
    def runs(self) -> bool:
        return self.marker == RUN or RUN_NEEDING.fullmatch(self.marker) is not None

    @property
    def needs(self) -> str | None:
        """The shared-data subpath the block reads, if any."""
        found = RUN_NEEDING.fullmatch(self.marker)
        return found.group(1) if found else None

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(REPO)}:{self.line}"


def parse_blocks(page: Path) -> list[Block]:
    lines = page.read_text(encoding="utf-8").splitlines()
    blocks, i = [], 0
    while i < len(lines):
        fence = re.match(r"^(\s*)(`{3,}|~{3,})\s*([\w+-]*)", lines[i])
        if not fence:
            i += 1
            continue
        close = re.compile(r"^\s*" + re.escape(fence.group(2)) + r"\s*$")
        end = next((j for j in range(i + 1, len(lines)) if close.match(lines[j])), len(lines))
        marker = lines[i - 1].strip() if i else ""
        blocks.append(Block(page, i + 1, fence.group(3).lower(), marker, "\n".join(lines[i + 1:end]) + "\n"))
        i = end + 1
    return blocks


ALL_BLOCKS = [b for page in PAGES for b in parse_blocks(page)]
COMMAND_BLOCKS = [b for b in ALL_BLOCKS if b.lang in SHELL | PYTHON]
COVERED_BLOCKS = [b for b in COMMAND_BLOCKS if COVERED.fullmatch(b.marker)]
RUN_PAGES = sorted({b.page for b in COMMAND_BLOCKS if b.runs})


# -- what a shell block invokes ------------------------------------------------------------------


def _commands(body: str) -> list[list[str]]:
    """The block's shell commands as token lists (continuations joined, comments dropped)."""
    text = body.replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        lexer = shlex.shlex(line, posix=True, punctuation_chars=";&|")
        lexer.whitespace_split = True
        lexer.commenters = "#"
        try:
            tokens = list(lexer)
        except ValueError:  # an unbalanced quote in a synopsis: split on blanks
            tokens = line.split("#")[0].split()
        cmd: list[str] = []
        for tok in tokens:
            if tok and set(tok) <= set(";&|"):
                out.append(cmd)
                cmd = []
            else:
                cmd.append(tok)
        out.append(cmd)
    return [c for c in out if c]


def _options(tokens: list[str]) -> list[str]:
    opts = []
    for tok in tokens:
        tok = tok.strip("[]()")
        if tok.startswith("--") and len(tok) > 2:
            opts.append(re.split(r"[=|\]]", tok)[0])
    return opts


@functools.cache
def _cli() -> object:
    return typer.main.get_command(app)


def _etouch_invocations(body: str) -> list[tuple[list[str], object, list[str]]]:
    """(subcommand words, the click command they name, the --options given) per `etouch-tools` call."""
    root = _cli()
    found = []
    for cmd in _commands(body):
        starts = [i for i, t in enumerate(cmd) if t in ("etouch-tools", "etouch_tools")]
        for start in starts:
            tokens = cmd[start + 1:]
            words, node = [], root
            for tok in tokens:
                if not hasattr(node, "commands") or tok.startswith("-"):  # a leaf command, or its options begin
                    break
                node = node.commands.get(tok)
                assert node is not None, f"`etouch-tools {' '.join(words + [tok])}` is not a command"
                words.append(tok)
            found.append((words, node, _options(tokens)))
    return found


# -- the convention ------------------------------------------------------------------------------


def test_every_command_block_is_marked() -> None:
    unmarked = [b.where for b in COMMAND_BLOCKS if not b.runs and not COVERED.fullmatch(b.marker)]
    assert not unmarked, (
        f"command blocks without `{RUN}` or `<!-- docs: covered-by tests/FILE.py::TEST -->` "
        f"on the line before the fence: {', '.join(unmarked)}"
    )


# Pages other branches add; linked from the README before they merge. Empty this once they exist.
PENDING_PAGES: set[str] = set()  # pages linked before they exist: none now


def test_relative_links_resolve() -> None:
    broken = []
    for page in PAGES:
        for n, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1):
            for target in re.findall(r"\]\(([^)\s]+)\)", line):
                path = target.split("#")[0]
                if not path or re.match(r"^[a-z+]+:", path):
                    continue
                resolved = (page.parent / path).resolve()
                rel = resolved.relative_to(REPO).as_posix() if resolved.is_relative_to(REPO) else str(resolved)
                if not resolved.exists() and rel not in PENDING_PAGES:
                    broken.append(f"{page.relative_to(REPO)}:{n}: {target}")
    assert not broken, "links to nothing: " + ", ".join(broken)


def test_every_etouch_tools_command_and_option_exists() -> None:
    """A renamed command or option breaks the docs here, not in a newcomer's terminal."""
    problems = []
    for b in COMMAND_BLOCKS:
        if b.lang not in SHELL:
            continue
        try:
            calls = _etouch_invocations(b.body)
        except AssertionError as exc:
            problems.append(f"{b.where}: {exc}")
            continue
        for words, command, options in calls:
            known = {o for p in command.params for o in (*p.opts, *p.secondary_opts)} | {"--help"}  # type: ignore[attr-defined]
            problems += [f"{b.where}: `etouch-tools {' '.join(words)}` has no option {o}" for o in options if o not in known]
    assert not problems, "\n".join(problems)


def _test_source(file: Path, name: str) -> str | None:
    tree = ast.parse(file.read_text(encoding="utf-8"))
    *owners, func = name.split("::")
    scope: list[ast.stmt] = tree.body
    for owner in owners:
        cls = next((n for n in scope if isinstance(n, ast.ClassDef) and n.name == owner), None)
        if cls is None:
            return None
        scope = cls.body
    node = next((n for n in scope if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef) and n.name == func), None)
    return None if node is None else ast.get_source_segment(file.read_text(encoding="utf-8"), node)


@functools.cache
def _run_test_alone(nodeid: str) -> tuple[int, str]:
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", nodeid], cwd=REPO,
                          capture_output=True, text=True, timeout=30 * 60)
    return done.returncode, done.stdout[-3000:]


def _check_the_test_passes(where: str, nodeid: str) -> None:
    """The named test passed in this run (it ran before this one), or passes when run now on its own."""
    outcome = outcome_in_this_session(nodeid)
    if outcome in (None, "not run"):
        code, out = _run_test_alone(nodeid)
        outcome = "failed" if code else "skipped" if re.search(r"\d+ skipped", out) else "passed"
        detail = out
    else:
        detail = "earlier in this run"
    if outcome == "skipped" and not REQUIRE_SHARED_DATA:
        pytest.skip(f"{where}: {nodeid} skipped here ({detail[-300:]})")
    assert outcome == "passed", f"{where}: {nodeid} {outcome} ({detail})"


@pytest.mark.slow  # it may run the named test, which may take minutes
@pytest.mark.after_others
@pytest.mark.parametrize("block", COVERED_BLOCKS, ids=lambda b: b.where)
def test_covered_by_names_a_test_that_runs_the_commands(block: Block) -> None:
    file_name, test_name = COVERED.fullmatch(block.marker).groups()  # type: ignore[union-attr]
    file = REPO / file_name
    assert file.is_file(), f"{block.where}: {file_name} does not exist"
    source = _test_source(file, test_name)
    assert source is not None, f"{block.where}: no test {test_name} in {file_name}"
    assert test_name.split("::")[-1].startswith("test"), f"{block.where}: {test_name} is not a test"
    if block.lang in SHELL:
        needed = [w for words, _, _ in _etouch_invocations(block.body) for w in words]
        needed += [o for cmd in _commands(block.body) for o in _options(cmd)]
        missing = sorted({w for w in needed if w not in source})
        assert not missing, f"{block.where}: {file_name}::{test_name} never mentions {', '.join(missing)}"
    _check_the_test_passes(block.where, f"{file_name}::{test_name}")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    bin_dir = str(Path(sys.executable).parent)  # where this venv's `etouch-tools` lives
    env["PATH"] = bin_dir + os.pathsep + env.get("PATH", "")
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    env.update(SHARED_DATA=str(SHARED_DATA), REPO=str(REPO), COLUMNS="100", NO_COLOR="1", MPLBACKEND="Agg")
    env.pop("DISPLAY", None)  # never open a window from the docs
    env.pop("WAYLAND_DISPLAY", None)
    return env


@pytest.mark.parametrize("page", RUN_PAGES, ids=lambda p: str(p.relative_to(REPO)))
@pytest.mark.slow
def test_run_blocks_of_a_page_succeed_in_order(page: Path, tmp_path: Path) -> None:
    work, scripts = tmp_path / "work", tmp_path / "scripts"
    work.mkdir()
    scripts.mkdir()
    env = _env()
    skipped = []
    for n, block in enumerate(b for b in COMMAND_BLOCKS if b.page == page and b.runs):
        if block.needs and not (SHARED_DATA / block.needs).exists():
            if REQUIRE_SHARED_DATA:
                pytest.fail(f"{block.where} needs {SHARED_DATA / block.needs}; ETOUCH_REQUIRE_SHARED_DATA is set")
            skipped.append(block.where)  # the page's other blocks still run (they must not need its output)
            continue
        if block.lang in SHELL:
            script = scripts / f"block{n}.sh"
            script.write_text("set -euo pipefail\n" + block.body, encoding="utf-8")
            argv = ["bash", str(script)]
        else:
            script = scripts / f"block{n}.py"
            script.write_text(block.body, encoding="utf-8")
            argv = [sys.executable, str(script)]
        done = subprocess.run(argv, cwd=work, env=env, capture_output=True, text=True, timeout=BLOCK_TIMEOUT_S)
        assert done.returncode == 0, (
            f"{block.where} exited {done.returncode}\n--- block\n{block.body}--- stdout\n{done.stdout[-3000:]}"
            f"--- stderr\n{done.stderr[-3000:]}"
        )
    if skipped:
        pytest.skip(f"the other blocks passed; {', '.join(skipped)} need {SHARED_DATA}, which is not here")


@pytest.mark.slow
def test_quick_start_is_what_ci_runs(tmp_path: Path) -> None:
    """The README's three quick-start commands: CI sets up and tests exactly so; `demo` runs here."""
    (quick,) = [b for b in COMMAND_BLOCKS if b.page.name == "README.md" and "etouch-tools demo" in b.body]
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8")
    assert "python3 -m venv .venv && . .venv/bin/activate && pip install '.[dev]'" in quick.body
    assert "python -m pytest" in quick.body
    for step in ("python3 -m venv .venv", ". .venv/bin/activate", "pip install -q '.[dev]'", "python -m pytest"):
        assert step in ci, f".ci/run no longer runs {step!r}"
    done = subprocess.run(["etouch-tools", "demo", "--out", str(tmp_path / "demo")], env=_env(), cwd=tmp_path,
                          capture_output=True, text=True, timeout=BLOCK_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    assert sorted(p.suffix for p in (tmp_path / "demo").iterdir()) == [".mcap", ".mcap", ".rrd"]
