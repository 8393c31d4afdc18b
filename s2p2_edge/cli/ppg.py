"""``s2p2-edge ppg``: self-supervised path and goal labels from any RGB-D source (S2P2's PPG)."""

from __future__ import annotations

from pathlib import Path

from ..ppg import dataset as ds
from ..ppg.builder import build_dataset
from ..ppg.options import PPG_OPTIONS, ppg_config
from ..ppg.pipeline import parse_shard
from ..sources.options import make_source_from
from .options import add_options, resolve


def add_parser(sub):
    p = sub.add_parser(
        "ppg",
        help="generate self-supervised path labels (PPG) from a source",
        description="Plan paths to random goals on costmaps built from RGB-D frames (S2P2 Algorithm 1) "
        "and write the path and goal labels, costmaps and 25-node paths as a dataset.",
    )
    add_options(p, PPG_OPTIONS, config=True)
    p.add_argument("--merge", nargs="+", metavar="DIR", help="instead of generating: merge shard folders into --out")
    return p


def run(args) -> int:
    values = resolve(args, PPG_OPTIONS)
    out = Path(values["out"])
    if args.merge:
        manifest = ds.merge(out, [Path(p) for p in args.merge])
        print(f"merged {len(args.merge)} folders into {out}: {manifest['total_samples']} samples")
        return 0
    config = ppg_config(values)
    shard = parse_shard(values["shard"])
    source_name = str(values["camera"]) + (
        f" (scene frames {values['scene_frames']})" if values["scene_frames"] else ""
    )
    with make_source_from(values) as source:
        done = build_dataset(
            source, out, config, source_name, frames=values["frames"], workers=values["workers"], shard=shard
        )
    manifest = done.manifest
    print(
        f"wrote {out}: {done.planned} goals on {done.planned // max(config.goals_per_frame, 1)} new frames, "
        f"{done.ok} planned, {done.skipped} frames skipped (other shards or done before), {done.failed} frames "
        f"without a ground plane; dataset now {manifest['total_samples']} samples {manifest['samples']}"
    )
    if done.stages:
        print(f"time per stage: {done.stage_shares()}")
    if manifest["total_samples"]:
        print(ds.format_mix(ds.path_mix(out)))
    return 0
