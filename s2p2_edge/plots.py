"""Figures people read, drawn with matplotlib: bench's latency (``bench --plot``) and the paper's Fig. 5
(``eval-paper``).

matplotlib is the optional ``plot`` extra (``pip install 's2p2-edge[plot]'``), imported only when a figure is
asked for, with its file-only backend (Agg): serve and the runtime never need it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import MissingDependencyError

#: Stages that run on the planning thread, in the order a frame passes them: their sum is (about) the frame's
#: end-to-end time. The safety costmap counts only when it is built after the planner (``bench --no-overlap``);
#: otherwise it runs on its worker beside the planner, and what the planning thread waits for it is
#: ``safety_wait``.
PLANNING_THREAD_STAGES = (
    "calibration",
    "costmap",
    "preprocess",
    "inference",
    "decode",
    "safety_wait",
    "safety_costmap",
    "safety_check",
    "fallback",
)


def pyplot():
    """matplotlib's pyplot on the Agg backend, or a :class:`MissingDependencyError` saying how to install it."""
    try:
        import matplotlib
    except ImportError:
        raise MissingDependencyError("figures need matplotlib, the plot extra: pip install 's2p2-edge[plot]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def bench_figure(result: dict, path: str | Path) -> Path:
    """bench's figure as a PNG: the per-frame breakdown into stages (stacked), the latency histogram of
    end-to-end and bare inference with their p50 and p99 marked, and both over the frames (milliseconds)."""
    plt = pyplot()
    per_frame = result["per_frame"]
    e2e = np.asarray(per_frame["end_to_end_ms"], float)
    bare = np.asarray(per_frame.get("bare_inference_ms") or [], float)
    on_worker = {"safety_costmap"} if result["config"].get("overlap", True) else set()
    stages = {
        name: np.asarray(values, float)
        for name, values in per_frame.get("stages_ms", {}).items()
        if name in PLANNING_THREAD_STAGES and name not in on_worker
    }
    model, source = result["model"], result["source"]
    fig, (ax_stack, ax_hist, ax_time) = plt.subplots(3, 1, figsize=(10, 11), constrained_layout=True)
    fig.suptitle(
        f"s2p2-edge bench: {model['name']} on {model['provider'] or 'python'}, "
        f"{result['config']['frames']} frames from {source['camera']} ({source['width']}x{source['height']})"
    )

    frames = np.arange(1, e2e.size + 1)
    bottom = np.zeros(e2e.size)
    for name in PLANNING_THREAD_STAGES:
        if name in stages and np.nansum(stages[name]) > 0:
            values = np.nan_to_num(stages[name])[: e2e.size]
            ax_stack.bar(frames, values, bottom=bottom, width=1.0, label=name, linewidth=0)
            bottom += values
    rest = np.clip(e2e - bottom, 0.0, None)
    ax_stack.bar(frames, rest, bottom=bottom, width=1.0, label="other", color="0.8", linewidth=0)
    ax_stack.set(title="where each frame's time goes (planning thread)", xlabel="frame", ylabel="ms")
    ax_stack.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize="small")

    series = [("end-to-end", e2e, "tab:blue"), ("bare inference", bare, "tab:orange")]
    series = [(name, values[np.isfinite(values)], colour) for name, values, colour in series if values.size]
    top = max(float(values.max()) for _, values, _ in series)
    bins = np.linspace(0.0, top * 1.05, 50)
    for name, values, colour in series:
        ax_hist.hist(values, bins=bins, alpha=0.6, color=colour, label=name)
        for q, style in ((50, "-"), (99, "--")):
            p = float(np.percentile(values, q))
            ax_hist.axvline(p, color=colour, linestyle=style, linewidth=1.2, label=f"{name} p{q} {p:.1f} ms")
    ax_hist.set(title="latency", xlabel="ms", ylabel="frames")
    ax_hist.legend(fontsize="small")

    for name, values, colour in series:
        ax_time.plot(np.arange(1, values.size + 1), values, color=colour, linewidth=1, label=name)
    ax_time.set(title="over the run", xlabel="frame", ylabel="ms", ylim=(0, top * 1.05))
    ax_time.legend(fontsize="small")
    return _save(fig, plt, path)


def quality_curve_figure(curve: list[dict], names: list[str], path: str | Path) -> Path:
    """The paper's Fig. 5 as a PNG: SR (%) per bin of the perceived costmap's distance from the truth, one line
    per planner, each bin's sample count under its label."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    x = np.arange(len(curve))
    for k, name in enumerate(names):
        ax.plot(x, [100 * b["sr"][k] for b in curve], marker="o", label=name)
    ax.set_xticks(x, [f"{b['d_min']:.2f}-{b['d_max']:.2f}\nn={b['n']}" for b in curve])
    ax.set(
        title="SR against the perceived costmap's quality (Fig. 5)",
        xlabel="costmap distance D (m), worse to the right",
        ylabel="SR (%)",
        ylim=(0, 100),
    )
    ax.grid(axis="y", alpha=0.3)
    ax.legend()
    return _save(fig, plt, path)


def _save(fig, plt, path: str | Path) -> Path:
    path = Path(path)
    try:
        fig.savefig(path, dpi=100)
    finally:
        plt.close(fig)
    return path
