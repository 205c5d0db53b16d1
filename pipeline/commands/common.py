"""Flags shared by several subcommands (standard library only: `--help` stays instant).

Flags over a config file: a command resolves its config with
``resolve_config(Cls, args.config, {"out": flag(args, "out"), ...})``; `flag` gives a flag's value only when
the user typed it (`advo.pipeline.cli.main` records which flags were typed), else None, which
`resolve_config` reads as "not given". So a config file's ``out:`` is not beaten by an argparse default,
and the defaults live in one place, the config dataclass.
"""
from __future__ import annotations

import argparse
from typing import Any

GIVEN = "_given"  # attribute of the parsed arguments: the dests the user typed (set by advo.pipeline.cli.main)
_SAME = object()


def given(args: argparse.Namespace, dest: str) -> bool:
    """Whether the flag stored at ``dest`` was typed on the command line. For arguments that did not come
    through `advo.pipeline.cli.main` (a test's hand-made Namespace), any value but None counts as typed."""
    typed = getattr(args, GIVEN, None)
    if typed is None:
        return getattr(args, dest, None) is not None
    return dest in typed


def flag(args: argparse.Namespace, dest: str, value: Any = _SAME) -> Any:
    """The override for `advo.depth.engine.config.resolve_config` of the flag at ``dest``: ``value`` (default:
    ``args.<dest>``) when the user typed the flag, else None ("not given": the config file's value, or the
    config's default, stands)."""
    if not given(args, dest):
        return None
    return getattr(args, dest) if value is _SAME else value


class _Unset(list):
    """The marker of `typed_dests` for list-valued flags (``action="append"`` copies and appends to it)."""


def typed_dests(parser: argparse.ArgumentParser, argv: list[str] | None) -> frozenset[str]:
    """The dests of every flag typed in ``argv`` (subcommands included): ``argv`` parsed once more with
    every default replaced by a marker; what still holds the marker was not typed. Counting flags
    (``-v``) are not tracked."""
    unset = object()
    saved = []

    def clear(p: argparse.ArgumentParser) -> None:
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in {id(s): s for s in action.choices.values()}.values():
                    clear(sub)
            elif (action.dest != argparse.SUPPRESS and action.default is not argparse.SUPPRESS
                  and not isinstance(action, argparse._CountAction)):
                saved.append((action, action.default))
                action.default = _Unset() if isinstance(action, (argparse._AppendAction, argparse._AppendConstAction,
                                                                 argparse._ExtendAction)) else unset

    clear(parser)
    try:
        namespace, _ = parser.parse_known_args(argv)
    finally:
        for action, default in saved:
            action.default = default
    return frozenset(k for k, v in vars(namespace).items() if not (v is unset or (type(v) is _Unset and not v)))


# The same names as `advo.depth.engine.precision.INFERENCE_PRECISIONS` (a test keeps them equal); not imported
# from there because that module imports torch.
PRECISIONS = ("auto", "fp32", "bf16", "fp16", "int8")
PRECISION_HELP = ("auto (default): fp16 AMP on CUDA; on CPUs with VNNI, AMX or AVX2 the depth net's inference in int8; "
                  "else (and for training and AD-VO) bf16 autocast on CPUs with AMX/AVX512-BF16, fp32 elsewhere; "
                  "fp16 needs CUDA; int8: the depth net's inference quantized (OpenVINO) on the ranges its checkpoint "
                  "carries, else calibrated on the input; not for training. Weights and losses stay float32")


def add_precision(parser: argparse.ArgumentParser, legacy: str | None = None) -> None:
    """``--precision``; ``legacy``: the old flag kept as a hidden alias ("--amp" = fp16, "--no-amp" = fp32)."""
    parser.add_argument("--precision", choices=PRECISIONS, default=None, help=PRECISION_HELP)
    if legacy == "--amp":
        parser.add_argument("--amp", dest="precision", action="store_const", const="fp16", help=argparse.SUPPRESS)
    elif legacy == "--no-amp":
        parser.add_argument("--no-amp", dest="precision", action="store_const", const="fp32", help=argparse.SUPPRESS)


def check_device(name: str | None) -> None:
    """Resolve ``--device`` before any work: a device that does not exist is one line, not a late failure."""
    if name and name != "auto":
        from advo.depth.engine.device import resolve_device  # imports torch: only when a device is named

        resolve_device(name)


def add_size(parser: argparse.ArgumentParser, help: str) -> None:
    """``--size WxH`` (also ``--size W H``), parsed by `advo.pipeline.data.sizes.parse_size` into a (W, H) tuple."""

    class _Size(argparse.Action):
        def __call__(self, parser, namespace, values, option_string=None):
            from advo.depth.errors import InputError
            from advo.pipeline.data.sizes import parse_size

            try:
                setattr(namespace, self.dest, parse_size(values))
            except InputError as exc:
                parser.error(str(exc))

    parser.add_argument("--size", nargs="+", action=_Size, metavar="WxH", help=help)


def add_sequences(parser: argparse.ArgumentParser, dest: str, help: str, required: bool = False) -> None:
    """``--seq NAME [NAME ...]``: the one spelling of "which sequences" for commands that take several;
    ``--seqs`` and ``--sequences`` (the spellings of earlier releases) stay as hidden aliases."""
    parser.add_argument("--seq", dest=dest, nargs="+", metavar="SEQ", required=required, help=help)
    for alias in ("--seqs", "--sequences"):
        parser.add_argument(alias, dest=dest, nargs="+", help=argparse.SUPPRESS)
