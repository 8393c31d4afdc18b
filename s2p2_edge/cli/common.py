"""Arguments shared by every subcommand that reads a frame source."""

from __future__ import annotations

import argparse

from .. import options
from ..sources import SourceOptions, make_source
from ..sources import options as source_opts
from ..sources.options import seg_model_option
from ..weights import existing_model
from .options import add_options


def as_argument_type(parse):
    """A library parser (its ValueError says why) as an argparse type (argparse's one-line error says the
    same)."""
    def convert(text: str):
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    convert.__name__ = parse.__name__
    return convert


positive_int = as_argument_type(options.positive_int)
positive_float = as_argument_type(options.positive_float)
port_number = as_argument_type(options.port_number)
filter_list = as_argument_type(source_opts.filter_list)
check_output_file = options.check_output_file


def bounded_float(low: float, high: float):
    """An argparse type: a finite number in ``low..high`` (``nan``, ``inf`` and values outside refused)."""
    return as_argument_type(options.bounded_float(low, high))


def add_source_arguments(parser: argparse.ArgumentParser, *, frames_default: int | None,
                         camera_default: str | None = "synthetic") -> None:
    """The frame-source options (:func:`s2p2_edge.sources.options.source_options`) with their defaults."""
    add_options(parser, source_opts.source_options(frames_default, camera_default), defaults=True)


def source_from_args(args: argparse.Namespace):
    return make_source(args.camera, source_options(args))


def source_options(args: argparse.Namespace) -> SourceOptions:
    """The :class:`SourceOptions` of :func:`add_source_arguments`' flags."""
    return SourceOptions(width=args.width, height=args.height, fps=args.fps, realtime=args.realtime,
                         loop=args.loop, filters=args.filters, scene_frames=getattr(args, "scene_frames", None))


def add_seg_model_argument(parser: argparse.ArgumentParser) -> None:
    add_options(parser, [seg_model_option()], defaults=True)


def seg_model_path(args: argparse.Namespace):
    """``--seg-model`` as a Path, or None; a one-line UsageError for a file that is not there."""
    return existing_model(getattr(args, "seg_model", None), "--seg-model")
