"""``s2p2-edge info``: what a frame source holds."""

from __future__ import annotations

import json

from .common import add_source_arguments, source_from_args


def add_parser(sub):
    p = sub.add_parser(
        "info",
        help="print what a frame source holds",
        description="Print a source's resolution, frame rate, intrinsics, depth scale and frame count.",
    )
    add_source_arguments(p, frames_default=None)
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    return p


def run(args) -> int:
    with source_from_args(args) as source:
        data = source.info().to_dict()
    if args.json:
        print(json.dumps(data, indent=2, default=str))
        return 0
    k = data["intrinsics"]
    print(f"{data['description']} ({data['kind']})")
    print(f"  resolution   {data['width']}x{data['height']}")
    print(f"  fps          {data['fps'] if data['fps'] is not None else 'unknown'}")
    print(f"  frames       {data['frames'] if data['frames'] is not None else 'unknown or endless'}")
    print(f"  intrinsics   fx={k['fx']:.2f} fy={k['fy']:.2f} cx={k['cx']:.2f} cy={k['cy']:.2f}")
    print(f"  depth scale  {data['depth_scale']} m per unit")
    print(f"  label        {'yes' if data['has_label'] else 'no'}")
    for key, value in data["extra"].items():
        print(f"  {key:<12} {value}")
    return 0
