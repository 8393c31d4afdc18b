"""Arguments shared by every subcommand that reads a frame source."""

from __future__ import annotations

import argparse

from .. import options
from ..sources import options as source_opts
from ..sources.options import seg_model_option
from ..weights import existing_model
from .options import add_options, argument_type


positive_int = argument_type(options.positive_int)
check_output_file = options.check_output_file


def add_source_arguments(
    parser: argparse.ArgumentParser, *, frames_default: int | None, camera_default: str | None = "synthetic"
) -> None:
    """The frame-source options (:func:`s2p2_edge.sources.options.source_options`) with their defaults."""
    add_options(parser, source_opts.source_options(frames_default, camera_default), defaults=True)


def source_from_args(args: argparse.Namespace):
    """The (unopened) frame source of :func:`add_source_arguments`' flags."""
    return source_opts.make_source_from(vars(args))


def add_seg_model_argument(parser: argparse.ArgumentParser) -> None:
    add_options(parser, [seg_model_option()], defaults=True)


def seg_model_path(args: argparse.Namespace):
    """``--seg-model`` as a Path, or None; a one-line UsageError for a file that is not there."""
    return existing_model(getattr(args, "seg_model", None), "--seg-model")
