"""The shared entry-point runner (gam_jax.utils.cli) and the launch scripts' command lines:
one ``error:`` line and exit 2 for user errors, tracebacks for bugs, one help line per
option, Warp quiet unless ``--verbose``."""

from __future__ import annotations

import ast
import dataclasses
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from gam_jax.utils import cli

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "JAX_PLATFORMS": "cpu", "COLUMNS": "200", "PYTHONUNBUFFERED": "1"}


def _script(path: Path, *args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(path), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=ENV, cwd=ROOT)


@dataclasses.dataclass(frozen=True)
class _Args:
    n: int = 1
    """A number."""


def _run(main, argv=(), **kw) -> int:
    with pytest.raises(SystemExit) as e:
        cli.run(main, _Args, argv=list(argv), **kw)
    return e.value.code


# --- gam_jax.utils.cli.run in this process ----------------------------------------------


def test_exit_status_is_mains():
    assert _run(lambda a: a.n, ["--n", "3"]) == 3
    assert _run(lambda a: None) == 0


def test_parse_errors_exit_2():
    assert _run(lambda a: 0, ["--no-such-option"]) == 2
    assert _run(lambda a: 0, ["--n", "three"]) == 2


@pytest.mark.parametrize(
    "exc",
    [
        ValueError("ModelConfig.width: must be positive (got -1)"),
        FileNotFoundError("checkpoint /x/y does not exist"),
        FileExistsError("/data/gam_sim/1.0.0: a complete dataset is already there"),
    ],
)
def test_user_errors_print_one_line_and_exit_2(exc, capsys, monkeypatch):
    monkeypatch.delenv("GAM_TRACEBACK", raising=False)

    def main(args):
        with cli.user_errors():
            raise exc

    assert _run(main) == 2
    err = capsys.readouterr().err
    assert err == f"error: {exc}\n"


def test_user_error_type_anywhere(capsys):
    def main(args):
        raise cli.UserError("no dataset at /d; run launch/make_demos.py first")

    assert _run(main) == 2
    assert capsys.readouterr().err == "error: no dataset at /d; run launch/make_demos.py first\n"


def test_traceback_on_request(capsys, monkeypatch):
    monkeypatch.setenv("GAM_TRACEBACK", "1")

    def main(args):
        with cli.user_errors():
            raise ValueError("bad value")

    assert _run(main) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and err.endswith("error: bad value\n")


def test_bugs_keep_their_traceback():
    """A ValueError outside user_errors(), or any other exception, is not a user error."""

    def main(args):
        with cli.user_errors():
            pass
        raise ValueError("shapes (3,) and (4,) not aligned")

    with pytest.raises(ValueError, match="not aligned"):
        cli.run(main, _Args, argv=[])

    def main2(args):
        with cli.user_errors():
            raise KeyError("params/blocks_0")  # not an input error type: a bug

    with pytest.raises(KeyError):
        cli.run(main2, _Args, argv=[])


def test_run_main_for_scripts_that_parse_their_own_arguments(capsys):
    """launch/pretrain.py's shape: main() parses argv itself, errors exit the same way."""

    def main():
        with cli.user_errors():
            raise FileNotFoundError("no dataset gam_sim in /d")

    with pytest.raises(SystemExit) as e:
        cli.run_main(main)
    assert e.value.code == 2 and capsys.readouterr().err == "error: no dataset gam_sim in /d\n"
    with pytest.raises(SystemExit) as e:
        cli.run_main(lambda: 5)
    assert e.value.code == 5


def test_user_errors_of_named_types_only(capsys):
    """``user_errors(DataError)`` around a whole training run: only that type is the user's."""

    class DataError(ValueError):
        pass

    def main(args):
        with cli.user_errors(DataError):
            raise DataError("dataset 'x': shard /d/x.tfrecord is unreadable")

    assert _run(main) == 2
    assert capsys.readouterr().err == "error: dataset 'x': shard /d/x.tfrecord is unreadable\n"

    def bug(args):
        with cli.user_errors(DataError):
            raise ValueError("shapes (3,) and (4,) not aligned")

    with pytest.raises(ValueError, match="not aligned"):
        cli.run(bug, _Args, argv=[])


def test_a_summary_dict_exits_0():
    """Scripts whose main returns its summary (tests read it) exit 0."""
    assert _run(lambda a: {"episodes": 3}) == 0


def test_interrupt_exits_130(capsys):
    def main(args):
        raise KeyboardInterrupt

    assert _run(main) == 130
    assert capsys.readouterr().err == "interrupted\n"


_HARD = textwrap.dedent(
    """
    import dataclasses, sys
    from gam_jax.utils import cli

    @dataclasses.dataclass(frozen=True)
    class Args:
        what: str = "ok"

    def main(args):
        if args.what == "user":
            with cli.user_errors():
                open("/no/such/file")
        if args.what == "bug":
            raise ZeroDivisionError("a bug")
        print("done")
        return 0

    cli.run(main, Args, hard_exit=True)
    print("unreachable")
    """
)


@pytest.mark.parametrize(
    "what, code, out, err",
    [
        ("ok", 0, "done\n", None),
        ("user", 2, "", "error: [Errno 2] No such file or directory: '/no/such/file'\n"),
        ("bug", 1, "", "ZeroDivisionError: a bug"),
    ],
)
def test_hard_exit(what, code, out, err, tmp_path):
    """os._exit after flushing: output is complete, nothing runs after, bugs still trace."""
    script = tmp_path / "hard.py"
    script.write_text(_HARD)
    proc = _script(script, "--what", what, timeout=120)
    assert proc.returncode == code and proc.stdout == out, proc
    if what == "user":
        assert proc.stderr == err
    if what == "bug":
        assert "Traceback" in proc.stderr and err in proc.stderr


# --- the launch scripts ----------------------------------------------------------------


def _field_docs(path: Path) -> dict[str, str]:
    """Field name -> the string literal right after it, of ``class Args`` in ``path``."""
    tree = ast.parse(path.read_text())
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Args")
    docs, body = {}, cls.body
    for node, nxt in zip(body, [*body[1:], None], strict=True):
        if isinstance(node, ast.AnnAssign):
            doc = nxt.value.value if isinstance(nxt, ast.Expr) else None
            docs[node.target.id] = doc if isinstance(doc, str) else ""
    return docs


@pytest.mark.parametrize("script", ["evaluate.py", "demo.py", "make_demos.py"])
def test_help_has_one_line_per_option(script):
    path = ROOT / "launch" / script
    docs = _field_docs(path)
    missing = [k for k, v in docs.items() if not v.strip()]
    assert not missing, f"{script}: fields without a docstring: {missing}"
    proc = _script(path, "--help", timeout=120)
    assert proc.returncode == 0, proc.stderr
    text = re.sub(r"[│╭╮╰╯─\s]+", " ", proc.stdout)  # tyro's boxes, wrapped lines
    start = text.find("positional arguments")  # the arguments, not the description
    text = text[start if start >= 0 else text.index("show this help message") :]
    for name, doc in docs.items():
        words = " ".join(doc.split()[:5])
        flag = "--" + name.replace("_", "-")
        if flag in text:  # an option: its help follows the flag and its metavar
            i = text.index(flag)
            assert words in text[i : i + 150 + len(doc)], (script, name, words)
        else:  # the positional argument
            assert words in text, (script, name, words)


def test_evaluate_user_errors_are_one_line(tmp_path):
    cases = [
        (["random", "--suite", "no_such_task"], "no_such_task"),
        ([str(tmp_path / "missing_policy")], "missing_policy"),
    ]
    for args, name in cases:
        proc = _script(ROOT / "launch" / "evaluate.py", *args, "--out", str(tmp_path))
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr, proc.stderr
        assert lines[-1].startswith("error: ") and name in lines[-1], lines


def test_demo_user_error_is_one_line(tmp_path):
    proc = _script(ROOT / "launch" / "demo.py", "--config", "da3-tiny", "--out", str(tmp_path))
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert proc.stderr.strip().splitlines()[-1].startswith("error: unknown DA3 config 'da3-tiny'")


# --- Warp's log ------------------------------------------------------------------------

_WARP = textwrap.dedent(
    """
    import dataclasses
    import warp as wp
    from gam_jax.sim import cli

    @dataclasses.dataclass(frozen=True)
    class Args:
        verbose: bool = False

    @wp.kernel
    def double(x: wp.array(dtype=float)):
        i = wp.tid()
        x[i] = 2.0 * x[i]

    def main(args):
        x = wp.array([1.0, 2.0], dtype=float, device="cpu")
        wp.launch(double, dim=2, inputs=[x], device="cpu")
        print("result", x.numpy().tolist())
        return 0

    cli.run(main, Args)
    """
)


def test_warp_is_quiet_unless_verbose(tmp_path):
    """The simulator's runner hides Warp's banner and per-module load lines by default."""
    pytest.importorskip("warp")
    script = tmp_path / "warp_kernel.py"
    script.write_text(_WARP)
    quiet = _script(script, timeout=300)
    loud = _script(script, "--verbose", timeout=300)
    for proc in (quiet, loud):
        assert proc.returncode == 0 and "result [2.0, 4.0]" in proc.stdout, proc.stderr
    assert "load on device" not in quiet.stdout + quiet.stderr
    assert "initialized" not in quiet.stdout + quiet.stderr
    assert "load on device" in loud.stdout + loud.stderr


def test_evaluate_crops_as_the_policy_directory_says():
    """launch/evaluate.py takes a policy directory's train_crop under the default protocol;
    --crop-area, --crop-wrist and the libero protocol's own crop win over it."""
    from gam_jax.sim.evaluator import EvalConfig
    from launch import evaluate as ev

    def crop(train_crop, **flags):
        args = ev.Args(checkpoint="x", **flags)
        base = EvalConfig.from_protocol(
            args.protocol, crop_area=args.crop_area, crop_wrist=args.crop_wrist
        )
        c = ev.with_train_crop(base, args, train_crop)
        return c.crop_area, c.crop_wrist

    assert crop(None) == (1.0, True)
    assert crop((0.9, False)) == (0.9, False)
    assert crop((0.9, False), crop_wrist=True) == (0.9, True)
    assert crop((0.9, False), crop_area=0.8) == (0.8, True)
    assert crop((0.8, False), protocol="libero") == (0.9, True)
