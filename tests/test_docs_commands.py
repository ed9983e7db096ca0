"""Every ``launch/*.py`` command written in README.md and docs/*.md, and every ``--flag``
quoted on its own there, parses with that script's command line (tyro's parser, as
``--help`` would build it; nothing runs). A renamed or mistyped flag (``--log.progress
false`` where tyro's boolean is ``--log.no-progress``) fails here instead of for a user."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import re
import shlex
import sys
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# Scripts whose command line is not tyro's (argparse with a fixed set of options).
NOT_TYRO = {"write_configs"}
# tyro.extras.get_parser is deprecated, but it is the parser tyro itself builds; no run.
pytestmark = pytest.mark.filterwarnings("ignore:get_parser:DeprecationWarning")


def _load(script: str):
    """launch/<script>.py as a module (their heavy imports sit inside main)."""
    launch = str(ROOT / "launch")
    if launch not in sys.path:
        sys.path.insert(0, launch)
    name = f"_docs_{script}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "launch" / f"{script}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses look their module up while the class is built
    spec.loader.exec_module(mod)
    return mod


@cache
def parser(script: str, preset: str | None = None):
    """The argparse parser tyro builds for ``script`` (for the trainers: of ``preset``)."""
    import tyro.extras

    mod = _load(script)
    if script in ("pretrain", "posttrain"):
        from gam_jax.train import config as C

        default = preset or ("gam-giant-posttrain" if script == "posttrain" else "demo")
        return tyro.extras.get_parser(C.TrainConfig, default=C.get_config(default))
    target = getattr(mod, "Args", None) or mod.main
    return tyro.extras.get_parser(target)


def parse_error(script: str, args: list[str]) -> str | None:
    """None when ``args`` parse for ``script``, else tyro's message. A missing required
    argument counts as parsing (a documented fragment may leave the positional out)."""
    preset = None
    if script in ("pretrain", "posttrain"):
        pretrain = _load("pretrain")
        preset, args = pretrain.split_preset(args, None)
        if preset is not None and preset.isupper():  # a placeholder: --preset NAME
            preset = None
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            parser(script, preset).parse_args(args)
    except SystemExit:
        text = err.getvalue()
        missing = "required" in text.lower()
        if missing and not re.search(r"unrecognized|invalid|expected", text, re.I):
            return None
        return " ".join(text.split())
    return None


def _tokens(text: str) -> list[str]:
    """A documented command's arguments: comments, ``...``, optional brackets, shell
    operators and what follows them dropped; ``{a,b}`` choices as their first."""
    text = re.split(r"\s#\s|\s*(?:;|&&|\|)\s", text)[0]
    text = re.sub(r"\{([^,}]+)(?:,[^}]*)?\}", r"\1", text).replace("[", " ").replace("]", " ")
    text = re.sub(r"(?<=\s)([^\s|]+)(?:\|[^\s|]+)+", r"\1", text)  # a|b: alternatives
    try:
        words = shlex.split(text)
    except ValueError:
        words = text.split()
    return [w for w in words if w not in ("...", "\\") and not w.startswith("...")]


def documented_commands() -> list[tuple[str, str, list[str]]]:
    """(where, script, args) of every ``launch/<script>.py ...`` in the docs, continuation
    lines (``\\``) joined; an inline one ends at its closing backtick."""
    out = []
    for doc in DOCS:
        lines = doc.read_text().splitlines()
        i = 0
        while i < len(lines):
            line, no = lines[i], i + 1
            while line.rstrip().endswith("\\") and i + 1 < len(lines):
                i += 1
                line = line.rstrip()[:-1] + " " + lines[i].strip()
            # A command: the script followed by a space or the end (not prose "(launch/x.py)").
            for m in re.finditer(r"launch/(\w+)\.py((?=\s|`|$)[^`\n]*)", line):
                script = m.group(1)
                if script in NOT_TYRO:
                    continue
                out.append((f"{doc.name}:{no}", script, _tokens(m.group(2))))
            i += 1
    return out


def quoted_flags() -> list[tuple[str, list[str]]]:
    """(where, args) of inline code that starts with a ``--flag`` (not part of a command)."""
    out = []
    for doc in DOCS:
        for no, line in enumerate(doc.read_text().splitlines(), 1):
            for m in re.finditer(r"`(--[a-z][^`]*)`", line):
                out.append((f"{doc.name}:{no}", _tokens(m.group(1))))
    return out


SCRIPTS = sorted(p.stem for p in (ROOT / "launch").glob("*.py") if p.stem not in NOT_TYRO)
COMMANDS = documented_commands()


def test_the_docs_document_commands():
    assert len(COMMANDS) > 40 and {"pretrain", "evaluate", "export"} <= {c[1] for c in COMMANDS}


@pytest.mark.parametrize(("where", "script", "args"), COMMANDS, ids=[c[0] for c in COMMANDS])
def test_documented_command_parses(where, script, args):
    assert script in SCRIPTS, f"{where}: launch/{script}.py does not exist"
    error = parse_error(script, args)
    assert error is None, f"{where}: launch/{script}.py {' '.join(args)}\n{error}"


def options(script: str) -> set[str]:
    return {o for a in parser(script)._actions for o in a.option_strings}


def quoted_flag_error(args: list[str]) -> str | None:
    """None when the quoted ``args`` (a ``--flag``, maybe with a value) parse for a script
    that has the flag. A dotted flag no script has is an error (it can only be ours); an
    undotted one may be another tool's (pip's ``--no-deps``) and is left alone."""
    flag = args[0].split("=", 1)[0]
    if flag.endswith("*") or flag in ("--help", "--preset"):
        return None
    having = [s for s in SCRIPTS if flag in options(s)]
    if not having:
        return f"no launch script has {flag}" if "." in flag else None
    errors = [parse_error(s, args) for s in having]
    if any(e is None or (len(args) == 1 and "expected" in e) for e in errors):
        return None  # parses (a lone flag whose value the prose leaves out counts)
    return errors[0]


def test_quoted_flags_parse_for_their_script():
    bad = [
        f"{where}: {' '.join(args)}: {err}"
        for where, args in quoted_flags()
        if (err := quoted_flag_error(args)) is not None
    ]
    assert not bad, "quoted flags that do not parse:\n" + "\n".join(bad)


def test_a_wrong_boolean_flag_is_caught():
    assert parse_error("pretrain", ["--log.progress", "false"]) is not None
    assert parse_error("pretrain", ["--log.no-progress"]) is None
    assert quoted_flag_error(["--checkpoint.async-save", "false"]) is not None
    assert quoted_flag_error(["--checkpoint.asyncsave"]) is not None  # a typo
    assert quoted_flag_error(["--checkpoint.no-async-save"]) is None
    assert quoted_flag_error(["--steps"]) is None
