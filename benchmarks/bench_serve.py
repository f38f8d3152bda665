"""The served policy, measured: round-trip latency per step, and served-sim deploy against `lego-min eval`.

    python benchmarks/bench_serve.py --checkpoint CKPT --eval-dir DIR --objects val-toys --out results/deploy/NAME.json

1. Latency: `lego-min serve` in its own process, a client sending one observation per step (two policy
   cameras at the checkpoint's image size, their masks, the state) over a localhost websocket; median and
   p99 round trip beside the 66.7 ms budget of DROID's 15 Hz loop, and the server's own inference time.
2. Agreement: `lego-min deploy --robot sim` through that server on the same trials as an existing
   evaluation folder (`--eval-dir`, its eval_info.json; same objects, seeds and placements), trial by trial:
   success and steps, and which safety limits fired where they differ.
Writes a small JSON for results/ (committed); never run it on ycb16 to tune anything.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent


def start_server(checkpoint: Path, threads: int) -> tuple[subprocess.Popen, str]:
    server = subprocess.Popen([sys.executable, "-m", "lego_min.cli", "serve", "--checkpoint", str(checkpoint), "--port", "0",
                               "--threads", str(threads)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in server.stdout:
        if line.startswith("serving "):
            return server, line.split(" on ")[1].split()[0]
    raise SystemExit("lego-min serve did not start: " + (server.stdout.read() if server.stdout else ""))


def latency(url: str, n: int) -> dict:
    from lego_min.deploy.client import PolicyClient

    with PolicyClient(url) as client:
        meta = client.metadata
        size, cameras = int(meta["image_size"]), meta["cameras"]
        rng = np.random.default_rng(0)
        rgb = {c: rng.integers(0, 255, (size, size, 3), dtype=np.uint8) for c in cameras}
        mask = {c: np.zeros((size, size), bool) for c in cameras}
        for m in mask.values():
            m[size // 3: 2 * size // 3, size // 3: 2 * size // 3] = True
        state = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4, 0.08], np.float32)
        client.reset()
        round_trip, infer = [], []
        for i in range(n + 10):
            t0 = time.perf_counter()
            reply = client.infer(rgb, state, mask)
            if i >= 10:  # the first few warm the caches
                round_trip.append(1000 * (time.perf_counter() - t0))
                infer.append(reply["server_timing"]["infer_ms"])
    rt = np.asarray(round_trip)
    return {"steps": n, "image_size": size, "cameras": cameras,
            "round_trip_ms": {"median": round(float(np.median(rt)), 2), "p99": round(float(np.percentile(rt, 99)), 2)},
            "server_infer_ms_median": round(float(np.median(infer)), 2), "budget_ms_15hz": round(1000 / 15, 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--eval-dir", type=Path, help="an evaluation of this checkpoint to compare the deploy with")
    parser.add_argument("--objects", nargs="+", default=["val-toys"])
    parser.add_argument("--episodes-per-object", type=int, default=1)
    parser.add_argument("--max-steps", type=int, default=160)
    parser.add_argument("--latency-steps", type=int, default=300)
    parser.add_argument("--threads", type=int, default=1, help="the server's torch threads")
    parser.add_argument("--deploy-out", type=Path, default=REPO / "data" / "deploy" / "bench")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    sys.path.insert(0, str(REPO))
    os.environ.setdefault("VK_ICD_FILENAMES", "/usr/share/vulkan/icd.d/lvp_icd.json")

    server, url = start_server(args.checkpoint, args.threads)
    result = {"command": "python benchmarks/bench_serve.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "checkpoint": str(args.checkpoint)}
    try:
        result["latency"] = latency(url, args.latency_steps)
        print(json.dumps(result["latency"]), flush=True)
        if args.eval_dir is not None:
            t0 = time.perf_counter()
            cmd = [sys.executable, "-m", "lego_min.cli", "deploy", "--robot", "sim", "--server", url, "--objects", *args.objects,
                   "--episodes-per-object", str(args.episodes_per_object), "--max-steps", str(args.max_steps),
                   "--out", str(args.deploy_out)]
            subprocess.run(cmd, cwd=REPO, check=True)
            deployed = json.loads((args.deploy_out / "deploy_info.json").read_text())
            evaluated = json.loads((args.eval_dir / "eval_info.json").read_text())
            events = {json.loads(line)["episode_ix"]: json.loads(line)["safety_events"]
                      for line in (args.deploy_out / "episodes.jsonl").read_text().splitlines()}
            by_key = {(e["object_id"], e["seed"]): e for e in evaluated["per_episode"]}
            trials, differ = [], []
            for d in deployed["per_episode"]:
                e = by_key.get((d["object_id"], d["seed"]))
                if e is None:
                    raise SystemExit(f"{args.eval_dir} has no trial {d['object_id']} seed {d['seed']}: compare the same trials")
                same = (d["success"] == e["success"], d["steps"] == e["steps"])
                trials.append({"object_id": d["object_id"], "placement": d["placement"], "deploy": d["success"],
                               "eval": e["success"], "deploy_steps": d["steps"], "eval_steps": e["steps"]})
                if not all(same):
                    differ.append({**trials[-1], "safety_limits_fired": sorted({x["limit"] for x in events[d["episode_ix"]]})})
            n = len(trials)
            result["agreement"] = {
                "n_trials": n, "same_success": sum(t["deploy"] == t["eval"] for t in trials),
                "same_success_and_steps": n - len(differ),
                "deploy_success": sum(t["deploy"] for t in trials), "eval_success": sum(t["eval"] for t in trials),
                "trials_with_a_safety_limit": sum(bool(v) for v in events.values()),
                "safety_limits_fired": deployed["safety_events"], "differ": differ,
                "deploy_latency_ms": deployed["latency_ms"], "seconds": round(time.perf_counter() - t0, 1),
            }
            result["trials"] = trials
            print(json.dumps({k: v for k, v in result["agreement"].items() if k != "differ"}), flush=True)
    finally:
        server.terminate()
        server.wait(timeout=30)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
