"""Flags shared by several subcommands (standard library only: `--help` stays instant)."""
from __future__ import annotations

import argparse

# The same names as `advo.depth.engine.precision.PRECISIONS` (a test keeps them equal); not imported
# from there because that module imports torch.
PRECISIONS = ("auto", "fp32", "bf16", "fp16")
PRECISION_HELP = ("auto (default): bf16 autocast on CPUs with AMX/AVX512-BF16, fp16 AMP on CUDA, else fp32; "
                  "fp16 needs CUDA. Weights and losses stay float32")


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
