"""Demo collection speed and grasp-planning success, measured small and extrapolated.

    python benchmarks/bench_demos.py                       # ~21 toys x 1 demo, 2 workers
    python benchmarks/bench_demos.py --toy-stride 12 --demos-per-toy 2 --workers 2
    python benchmarks/bench_demos.py --toy-stride 5 --no-render          # success by size on 50 toys

Prints: successful demos/min for planning + physics alone (no rendering), ms per rendered camera frame,
the render share of the total, demos/min with rendering, success by number of primitives, and the time a
1000-demo dataset (250 toys x 4, two policy cameras) would take at the measured rates. The machine may be
shared: the load average at start and end is printed next to the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")


def cpu_seconds() -> float:
    """CPU time of this process and its finished children (the spawned workers): contention-free cost."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--toy-stride", type=int, default=12, help="every k-th toy of the paper's 250 (12 -> 21 toys)")
    parser.add_argument("--demos-per-toy", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--image-size", type=int, default=128)
    parser.add_argument("--no-render", action="store_true", help="planning + physics only (success statistics)")
    parser.add_argument("--out", type=Path, default=None, help="keep the dataset here (default: a temp folder)")
    args = parser.parse_args()

    from lego_min.sim.collect import CollectConfig, collect_demos, format_stats
    from lego_min.sim.recording import read_json
    from lego_min.sim.replay import render_observations
    from lego_min.toys import paper_toy_set, save_toys

    root = Path(tempfile.mkdtemp(prefix="bench_demos_")) if args.out is None else args.out
    root.mkdir(parents=True, exist_ok=True)
    toys = paper_toy_set()[:: args.toy_stride]
    save_toys(toys, root / "toys.json")
    load_start = os.getloadavg()[0]

    t0, c0 = time.perf_counter(), cpu_seconds()
    dataset = collect_demos(CollectConfig(out=root / "ds", toys=str(root / "toys.json"), demos_per_toy=args.demos_per_toy,
                                          workers=args.workers, progress=False))
    plan_seconds, plan_cpu = time.perf_counter() - t0, cpu_seconds() - c0
    stats = read_json(dataset / "stats.json")
    demos = stats["episodes"]

    if args.no_render:
        print(format_stats(stats))
        print(f"\ntoys {len(toys)}, demos {demos}, workers {args.workers}; load average {load_start:.1f} at start, "
              f"{os.getloadavg()[0]:.1f} at end, on {os.cpu_count()} cores")
        marginal = sum(t.get("cpu_seconds", 0.0) for t in stats["per_toy"].values())
        print(f"planning + physics: {plan_seconds:.1f}s wall -> {60 * demos / plan_seconds:.1f} successful demos/min; "
              f"{marginal / max(demos, 1):.2f} CPU-s/demo -> {60 * min(args.workers, os.cpu_count() or 1) * demos / max(marginal, 1e-9):.0f} "
              "demos/min on idle cores")
        if args.out is None:
            shutil.rmtree(root)
        return

    t0, c0 = time.perf_counter(), cpu_seconds()
    render_observations(dataset, image_size=args.image_size, cameras=("left", "right"), workers=args.workers, progress=False)
    render_seconds, render_cpu = time.perf_counter() - t0, cpu_seconds() - c0
    render = read_json(dataset / f"render_{args.image_size}.json")
    load_end = os.getloadavg()[0]

    plan_rate = 60 * demos / plan_seconds
    total_rate = 60 * demos / (plan_seconds + render_seconds)
    frames_per_demo = render["frames"] / max(render["episodes"], 1)
    print(format_stats(stats))
    print()
    print(f"toys {len(toys)}, demos {demos}, workers {args.workers}, image {args.image_size}px, cameras left+right")
    print(f"load average (1 min): {load_start:.1f} at start, {load_end:.1f} at end, on {os.cpu_count()} cores")
    print(f"planning + physics (no rendering): {plan_seconds:.1f}s wall -> {plan_rate:.1f} successful demos/min")
    print(f"rendering: {render_seconds:.1f}s wall, {render['ms_per_frame']:.1f} ms per camera frame (per worker, "
          f"env creation excluded), {frames_per_demo:.0f} frames per demo")
    print(f"render share of total time: {render_seconds / (plan_seconds + render_seconds):.0%}")
    print(f"with rendering: {total_rate:.1f} successful demos/min")
    per_demo = (plan_seconds + render_seconds) / max(demos, 1)
    print(f"extrapolated 1000-demo dataset (250 toys x 4) at this wall-clock rate: {1000 * per_demo / 60:.0f} min "
          f"(planning {1000 * plan_seconds / max(demos, 1) / 60:.0f} min + rendering {1000 * render_seconds / max(demos, 1) / 60:.0f} min)")
    cores = min(args.workers, os.cpu_count() or 1)
    # marginal CPU cost per demo (measured inside the workers) vs fixed start-up (spawn, imports, env creation)
    plan_marginal = sum(t.get("cpu_seconds", 0.0) for t in stats["per_toy"].values())
    render_marginal = render["cpu_seconds"]
    fixed = (plan_cpu - plan_marginal) + (render_cpu - render_marginal)
    n = max(demos, 1)
    print(f"CPU time: planning + physics {plan_marginal / n:.2f} CPU-s/demo (failed attempts included), rendering "
          f"{render_marginal / n:.2f} CPU-s/demo ({render['cpu_ms_per_frame']:.1f} CPU-ms per camera frame, scene "
          f"resets included); start-up {fixed:.0f} CPU-s for this run ({args.workers} workers x 2 stages)")
    print(f"on {cores} otherwise idle cores: {60 * cores / (plan_marginal / n):.0f} demos/min planning + physics, "
          f"{60 * cores / ((plan_marginal + render_marginal) / n):.0f} demos/min with rendering")
    big = (fixed + 1000 * (plan_marginal + render_marginal) / n) / cores / 60
    print(f"extrapolated from CPU time: 1000 demos (250 toys x 4, left+right at {args.image_size}px) in {big:.0f} min "
          f"on {cores} idle cores (planning {1000 * plan_marginal / n / cores / 60:.0f} min, rendering "
          f"{1000 * render_marginal / n / cores / 60:.0f} min, start-up {fixed / cores / 60:.1f} min)")
    print("success per attempt (one reset + at most one executed grasp) by number of primitives:")
    for k, row in stats["by_n_primitives"].items():
        print(f"  {k}: {row['successes']}/{row['attempts']} = {row['success_rate']:.2f}  ({row['toys']} toys)")
    summary = dict(toys=len(toys), demos=demos, workers=args.workers, plan_seconds=plan_seconds, render_seconds=render_seconds,
                   plan_cpu_seconds=plan_cpu, render_cpu_seconds=render_cpu, plan_marginal_cpu=plan_marginal,
                   render_marginal_cpu=render_marginal, extrapolated_1000_min=big,
                   plan_demos_per_min=plan_rate, total_demos_per_min=total_rate, ms_per_frame=render["ms_per_frame"],
                   load_start=load_start, load_end=load_end, by_n_primitives=stats["by_n_primitives"])
    (root / "bench_demos.json").write_text(json.dumps(summary, indent=1))
    if args.out is None:
        shutil.rmtree(root)


if __name__ == "__main__":
    main()
