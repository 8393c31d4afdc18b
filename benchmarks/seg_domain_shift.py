"""The learned segmentation on floors it has never seen, and what SSLG's self-supervised fine-tuning does.

The shipped network over-calls real paving (docs/results.md): its colour model is the synthetic world's
floors. This benchmark reproduces that shift inside the synthetic world, where the truth is known, and
measures the fix a user has (``train-seg --labels depth --init``):

1. a network trained on indoor scenes (rooms, corridors: tiles, wood, carpet, lino) with truth labels;
2. scored, fused with depth, on outdoor scenes (plazas, sidewalks: paving, concrete) it never saw;
3. fine-tuned on *other* outdoor frames with the depth segmentation's labels only (no truth: what an
   owner's recordings give), then scored again on the same outdoor frames.

It prints, side by side on the outdoor test frames, depth alone, the network before and after fine-tuning:
drivable precision and recall of the fusion, obstacle recall, and the depth-flat test (obstacles pressed
into the ground's depth, found with the image and with the mean colour). Needs torch; about 10 minutes on
2 CPU cores with the defaults::

    python benchmarks/seg_domain_shift.py --threads 2
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from s2p2_edge_train import segnet  # noqa: E402
from s2p2_edge.planner import processing_frame  # noqa: E402
from s2p2_edge.progress import Progress  # noqa: E402
from s2p2_edge.sources import read_frames  # noqa: E402
from s2p2_edge.sources.synthetic import SyntheticConfig, SyntheticSource  # noqa: E402

INDOOR = ("indoor_room", "corridor")
OUTDOOR = ("plaza", "sidewalk")


def gather(seed: int, kinds: tuple[str, ...], frames: int, labels: str, what: str) -> segnet.SegData:
    source = SyntheticSource(SyntheticConfig(seed=seed, scene_kinds=kinds, frames_per_scene=8))
    m = segnet.SegNetConfig()
    with source, Progress(f"seg_domain_shift: {what}", frames) as progress:
        return segnet.collect(
            (processing_frame(f) for f in read_frames(source, frames)), labels, m.input_height, m.input_width, progress
        )


def scores(model, data: segnet.SegData) -> dict:
    return segnet.evaluate(model, data, blind_rgb=segnet.mean_rgb(data))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--train-frames", type=int, default=600)
    p.add_argument("--epochs", type=int, default=6)
    p.add_argument("--tune-frames", type=int, default=300)
    p.add_argument("--tune-epochs", type=int, default=3)
    p.add_argument("--test-frames", type=int, default=120)
    p.add_argument("--threads", type=int)
    p.add_argument("--json", help="also write the results to this JSON file")
    args = p.parse_args(argv)
    base_data = gather(11, INDOOR, args.train_frames, "truth", "indoor frames (truth labels)")
    tune_data = gather(12, OUTDOOR, args.tune_frames, "depth", "outdoor frames (depth labels only)")
    test_data = gather(13, OUTDOOR, args.test_frames, "truth", "outdoor test frames")
    with tempfile.TemporaryDirectory(prefix="seg-shift-") as tmp:
        base_cfg = segnet.SegTrainConfig(source="synthetic (indoor)", frames=args.train_frames, epochs=args.epochs)
        segnet.train(base_cfg, Path(tmp) / "base", threads=args.threads, data=base_data)
        base, _, _ = segnet.load(Path(tmp) / "base" / "last.pt")
        tune_cfg = segnet.SegTrainConfig(
            source="synthetic (outdoor)",
            frames=args.tune_frames,
            labels="depth",
            epochs=args.tune_epochs,
            lr=5e-4,
            init=str(Path(tmp) / "base" / "last.pt"),
        )
        segnet.train(tune_cfg, Path(tmp) / "tuned", threads=args.threads, data=tune_data)
        tuned, _, _ = segnet.load(Path(tmp) / "tuned" / "last.pt")
    before, after = scores(base, test_data), scores(tuned, test_data)
    rows = [
        ("drivable precision", "drivable_precision_depth", "drivable_precision_fused"),
        ("drivable recall", "drivable_recall_depth", "drivable_recall_fused"),
        ("obstacle recall", "obstacle_recall_depth", "obstacle_recall_fused"),
        ("depth-flat obstacles, image", None, "flat_recall"),
        ("depth-flat obstacles, mean colour", None, "flat_recall_blind"),
    ]
    print(
        f"{len(test_data)} outdoor test frames; network trained on {len(base_data)} indoor frames, fine-tuned on "
        f"{len(tune_data)} other outdoor frames with depth labels"
    )
    print(f"{'':36s} {'depth alone':>12s} {'indoor net':>12s} {'fine-tuned':>12s} {'tuned/indoor':>13s}")
    for name, depth_key, key in rows:
        depth = f"{before[depth_key]:12.3f}" if depth_key else f"{'':>12s}"
        ratio = after[key] / before[key] if before[key] else float("nan")
        print(f"{name:36s} {depth} {before[key]:12.3f} {after[key]:12.3f} {ratio:13.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"before": before, "after": after}, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
