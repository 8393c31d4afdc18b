"""``s2p2-edge sim``: closed-loop navigation episodes in the synthetic world with any local planner."""

from __future__ import annotations

import json
from pathlib import Path

from ..nav.local_planners import make_local_planner
from ..nav.sim import run_episode, summarise
from ..nav.sim_options import SIM_OPTIONS, sim_run
from ..progress import Progress
from .options import add_options, resolve


def add_parser(sub):
    p = sub.add_parser(
        "sim",
        help="closed-loop navigation episodes: global PRM + Algorithm 2 + a local planner",
        description="Runs episodes in the synthetic world: random start and goal far apart, a global path on the "
        "world map, intermediate goals by Algorithm 2, the local planner on what the camera renders, "
        "a path follower (--follower) on a differential-drive wheelchair with its 1 m x 0.5 m "
        "footprint. Reports success (the goal reached without collision in time), collisions, "
        "time, length and turning cost. Deterministic from --seed.",
    )
    add_options(p, SIM_OPTIONS, config=True)
    p.add_argument("--video", help="draw the first episode: an .mp4 file, or a folder for PNG frames")
    p.add_argument("--png", help="draw every episode's end as PNG into this folder")
    p.add_argument("--json", help="write the per-episode results and the summary to this JSON file")
    return p


def run(args) -> int:
    run_ = sim_run(resolve(args, SIM_OPTIONS))
    config = run_.config
    planner = make_local_planner(run_.planner, guarded=run_.guarded)
    png_dir = Path(args.png) if args.png else None
    if png_dir is not None:
        png_dir.mkdir(parents=True, exist_ok=True)
    results = []
    try:
        with Progress(f"sim {planner.name} {config.scene}", run_.episodes, unit="episodes") as bar:
            for k in range(run_.episodes):
                index = run_.first + k
                draw = (args.video is not None and k == 0) or png_dir is not None
                result = run_episode(planner, config, index, record=draw)
                results.append(result)
                print(
                    f"episode {index} ({result.scene}): {result.outcome} in {result.time_s:.1f} s, "
                    f"{result.path_length_m:.1f} m driven of a {result.global_length_m:.1f} m route, "
                    f"{result.goals} goals, TC {result.turning_cost:.3f}, {result.failed_plans}/{result.plans} "
                    f"plans failed",
                    flush=True,
                )
                if draw:
                    _draw(result, args.video if k == 0 else None, png_dir)
                bar.update(status=f"SR {sum(r.success for r in results)}/{len(results)}")
    finally:
        planner.close()
    summary = summarise(results)
    print(
        f"{planner.name} {config.scene}: SR {100 * summary['sr']:.1f}% ({run_.episodes} episodes), collisions "
        f"{100 * summary['collision_rate']:.1f}%, timeouts {summary['timeouts']}; on success: "
        f"{summary['time_s']:.1f} s, {summary['path_length_m']:.1f} m, TC {summary['turning_cost']:.3f}"
    )
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "planner": planner.name,
                    "scene": config.scene,
                    "seed": config.seed,
                    "noise": config.label_noise,
                    "summary": summary,
                    "episodes": [r.to_dict() for r in results],
                },
                indent=2,
            )
            + "\n"
        )
    return 0


def _draw(result, video: str | None, png_dir: Path | None) -> None:
    from ..nav.sim_viz import draw_episode, write_video
    from ..viz import write_png

    if video is not None:
        print(f"wrote {write_video(result.trace, video)}")
    if png_dir is not None:
        write_png(png_dir / f"episode_{result.index:04d}.png", draw_episode(result.trace))
