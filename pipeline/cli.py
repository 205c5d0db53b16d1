"""The `advo` console script: a thin layer over the stage modules.

Subcommands are registered by module name and imported on demand; nothing heavy (torch, open3d, cv2)
is imported before a subcommand actually runs. Known errors (`InputError`, missing files) become one
line on stderr and exit status 2. Ctrl-C at any moment, from the first statement of this module on, is
one line (``advo: interrupted``) and exit status 130: before `main` runs there is nothing to clean up, so
the process ends at once; inside it the interrupt unwinds (staging folders are removed), also when it
lands in the import of a compiled extension, which turns it into an ImportError.
"""
from __future__ import annotations

import os
import signal
import sys

INTERRUPTED = "advo: interrupted"


def _interrupted_before_main(signum, frame) -> None:  # nothing is written yet: end at once, quietly
    os.write(2, f"{INTERRUPTED}\n".encode())
    os._exit(130)


# the console script or -m, not a library import; an inherited SIG_IGN (a job started with &) stays ignored
if os.path.basename(sys.argv[0]) in ("advo", "cli.py") and signal.getsignal(signal.SIGINT) is signal.default_int_handler:
    signal.signal(signal.SIGINT, _interrupted_before_main)

import argparse  # noqa: E402  (after the handler: an interrupt in these imports is one line too)
import importlib  # noqa: E402
import logging  # noqa: E402
import re  # noqa: E402

from advo.pipeline import __version__  # noqa: E402
from advo.pipeline.commands.common import GIVEN, typed_dests  # noqa: E402

# name -> module under pipeline.commands; order is the order shown in --help.
COMMANDS: dict[str, str] = {
    "demo": "demo_cmd",
    "run": "run_cmd",
    "synth": "synth_cmd",
    "depth": "depth_cmd",
    "cache": "cache_cmd",
    "vo": "vo_cmd",
    "eval": "eval_cmd",
    "export-ply": "export_ply_cmd",
    "baseline": "baseline_cmd",
}


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors that exit 2 in one line: ``advo SUB: error: ... (see 'advo SUB --help')``."""

    def error(self, message: str):
        message = " ".join(message.split())  # one line, whatever argparse composed
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


# torch re-raises an exception from a DataLoader worker as the same type with the message
# "Caught X in DataLoader worker process N.\nOriginal Traceback (most recent call last): ...\nmod.X: msg"
# (torch._utils.ExceptionWrapper.reraise); the user's one line is the last "X: msg" line.
_WORKER_ERROR = re.compile(r"\ACaught (\w+) [^\n]*\nOriginal Traceback")


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` as one line; for a DataLoader worker's exception, the original message."""
    text = str(exc)
    worker = _WORKER_ERROR.match(text)
    if worker:
        head = re.compile(rf"^(?:[\w.]+\.)?{re.escape(worker.group(1))}: (.*)$")
        found = [m.group(1) for m in map(head.match, text.splitlines()) if m]
        if found:
            text = found[-1]
    return " ".join(text.split()) or type(exc).__name__


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="advo",
        description="Metric-scale monocular visual odometry: raw RGB video -> depth -> AD-VO trajectory "
        "and coloured point cloud. Run `advo SUB --help` for each subcommand.",
    )
    parser.add_argument("--version", action="version", version=f"advo {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", metavar="SUB", parser_class=_Parser)
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(f"advo.pipeline.commands.{module_name}")
        p = sub.add_parser(name, help=module.HELP, description=getattr(module, "DESCRIPTION", module.HELP),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def _chosen_parser(parser: argparse.ArgumentParser, args: argparse.Namespace) -> argparse.ArgumentParser:
    """The innermost (sub)parser ``args`` went through, e.g. the one of ``advo depth train``."""
    while True:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction) and getattr(args, action.dest, None) in action.choices:
                parser = action.choices[getattr(args, action.dest)]
                break
        else:
            return parser


def _configure_logging(verbose: int, quiet: bool) -> None:
    level = logging.WARNING if quiet else (logging.DEBUG if verbose > 1 else logging.INFO)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s" if verbose > 1 else "%(message)s")


HUGEPAGE_ENV = "NUMPY_MADVISE_HUGEPAGE"


def disable_numpy_hugepage_advice() -> bool:
    """Turn numpy's transparent-huge-page advice off for this process and the workers it starts, unless
    the environment sets ``NUMPY_MADVISE_HUGEPAGE`` (the user's choice wins); returns whether it is off.

    numpy advises the kernel to back every array of 4 MiB or more with huge pages. Where the kernel's
    THP defrag policy is ``madvise`` (a common default), a page fault in such an array may compact
    memory before it returns, which makes the cloud stage's wall time swing widely from run to run
    (measurements: docs/experiments.md). Same arrays, smaller pages. Process state, so the CLI sets it,
    never the library.
    """
    if os.environ.get(HUGEPAGE_ENV, "").strip():
        return os.environ[HUGEPAGE_ENV].strip() == "0"
    os.environ[HUGEPAGE_ENV] = "0"  # numpy reads it at import: processes started later
    import numpy as np

    multiarray = getattr(np, "_core", None) or np.core  # numpy 2 / numpy 1
    setter = getattr(getattr(multiarray, "multiarray", None), "_set_madvise_hugepage", None)
    if setter is None:
        return False
    setter(False)  # this process: numpy may be imported already
    return True


def _caused_by_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` is, or was raised while handling, a KeyboardInterrupt (an ImportError of a compiled
    module interrupted mid-initialisation is one)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


def main(argv: list[str] | None = None) -> int:
    try:
        if signal.getsignal(signal.SIGINT) is _interrupted_before_main:
            signal.signal(signal.SIGINT, signal.default_int_handler)  # from here an interrupt unwinds
        return _main(argv)
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return 130
    except SystemExit:
        raise
    except BaseException as exc:
        if _caused_by_interrupt(exc):
            print(INTERRUPTED, file=sys.stderr)
            return 130
        raise


def console() -> int:
    """The ``advo`` console script: `main`, and after an interrupt an immediate exit with status 130. Finalising the
    interpreter then would run extensions' exit hooks (Open3D prints its memory statistics and can turn the status
    into 1); staged outputs were already removed while the interrupt unwound. After a finished command an
    interrupt is ignored: the outputs are written and only the interpreter's exit is left."""
    status = main()
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        # the work is done: Python resets that handler to the default action as it finalises, and an
        # interrupt in the extensions' exit code after it would kill the process by the signal (no message)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if status == 130:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    return status


def _main(argv: list[str] | None) -> int:
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # argparse would report these from the top parser; name the subcommand they were given to
        _chosen_parser(parser, args).error(f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    setattr(args, GIVEN, typed_dests(parser, argv))  # flags over a config only when typed (commands.common.flag)
    _configure_logging(args.verbose, args.quiet)
    from advo.depth.errors import InputError  # light: no torch
    disable_numpy_hugepage_advice()  # process state: the CLI's to set, never the library's

    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        print(f"advo: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"advo: error: {exc.filename or _one_line(exc)}: no such file or directory", file=sys.stderr)
        return 2
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except OSError as exc:  # not knowable in advance (disk full, permissions changed mid-run): one line, status 1
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"advo: error: {where}{exc.strerror or _one_line(exc)}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(console())
