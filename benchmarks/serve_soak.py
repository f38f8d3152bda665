"""`lego-min serve` under load: two robots' clients in a bounded loop on 127.0.0.1 (issue 40 §7).

    python benchmarks/serve_soak.py --checkpoint checkpoints/course-detpool --requests 1000 --out results/deploy/soak/serve_soak

The server takes one robot at a time (its history is one episode's). Each of the two client processes runs
episodes of --episode-steps requests (reset, then one observation per step) until it has sent --requests; a
client the server turns away while the other is in an episode must get the one-line busy refusal, waits
--retry-s and tries again. Every request must get an answer or that refusal: anything else is counted and fails
the run. Reported: p50 / p99 round trip per answered request, refusals, other failures, and the server's
resident memory at the start (after loading) and the end. Writes <out>.json and <out>.md; a measurement, never a
timed assertion.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))


def start_server(checkpoint: Path, threads: int) -> tuple[subprocess.Popen, str]:
    server = subprocess.Popen([sys.executable, "-m", "lego_min.cli", "serve", "--checkpoint", str(checkpoint), "--port",
                               "0", "--threads", str(threads)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
    for line in server.stdout:
        if line.startswith("serving "):
            return server, line.split(" on ")[1].split()[0]
    raise SystemExit("lego-min serve did not start: " + (server.stdout.read() if server.stdout else ""))


def resident_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return round(int(line.split()[1]) / 1024, 1)
    return float("nan")


def client(url: str, requests: int, episode_steps: int, retry_s: float, seed: int, results) -> None:
    """One robot: episodes until `requests` were answered; the busy refusals and any other failure counted."""
    from lego_min.deploy.client import PolicyClient, ServerBusy

    round_trips, busy, failures, sent = [], 0, [], 0
    rng = np.random.default_rng(seed)
    state = np.array([0.0, np.pi / 8, 0.0, -np.pi * 5 / 8, 0.0, np.pi * 3 / 4, np.pi / 4, 0.08], np.float32)
    while sent < requests:
        try:
            with PolicyClient(url, connect_timeout=10) as robot:
                size, cameras = int(robot.metadata["image_size"]), robot.metadata["cameras"]
                robot.reset()
                for _ in range(min(episode_steps, requests - sent)):
                    rgb = {c: rng.integers(0, 255, (size, size, 3), dtype=np.uint8) for c in cameras}
                    mask = {c: np.zeros((size, size), bool) for c in cameras}
                    for m in mask.values():
                        m[size // 3: 2 * size // 3, size // 3: 2 * size // 3] = True
                    t0 = time.perf_counter()
                    reply = robot.infer(rgb, state + 0.01 * rng.standard_normal(8).astype(np.float32), mask)
                    round_trips.append(1000 * (time.perf_counter() - t0))
                    sent += 1
                    if np.asarray(reply["actions"]).ndim != 2:
                        failures.append(f"reply without an action chunk: {sorted(reply)}")
        except ServerBusy as refusal:
            busy += 1
            if len(str(refusal).splitlines()) != 1:
                failures.append(f"a busy refusal of several lines: {refusal!r}")
            time.sleep(retry_s)
        except Exception as error:  # anything but an answer or the refusal
            failures.append(f"{type(error).__name__}: {error}")
            sent += 1
    results.put({"seed": seed, "round_trips_ms": round_trips, "busy_refusals": busy, "failures": failures})


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, default=REPO / "checkpoints" / "course-detpool")
    parser.add_argument("--clients", type=int, default=2)
    parser.add_argument("--requests", type=int, default=1000, help="answered requests per client")
    parser.add_argument("--episode-steps", type=int, default=50)
    parser.add_argument("--retry-s", type=float, default=0.05)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, required=True, help="writes <out>.json and <out>.md")
    args = parser.parse_args()

    server, url = start_server(args.checkpoint, args.threads)
    try:
        time.sleep(1.0)
        memory_start = resident_mb(server.pid)
        t0 = time.perf_counter()
        context = mp.get_context("spawn")
        results = context.Queue()
        clients = [context.Process(target=client, args=(url, args.requests, args.episode_steps, args.retry_s, seed, results))
                   for seed in range(args.clients)]
        for process in clients:
            process.start()
        per_client = [results.get(timeout=3600) for _ in clients]
        for process in clients:
            process.join(60)
        seconds = time.perf_counter() - t0
        memory_end = resident_mb(server.pid)
        alive = server.poll() is None
    finally:
        server.terminate()
        server.wait(30)
    trips = np.concatenate([np.asarray(c["round_trips_ms"]) for c in per_client])
    failures = [f for c in per_client for f in c["failures"]]
    result = {
        "command": "python benchmarks/serve_soak.py " + " ".join(sys.argv[1:]),
        "checkpoint": str(args.checkpoint), "clients": args.clients, "requests_per_client": args.requests,
        "episode_steps": args.episode_steps, "server_threads": args.threads,
        "answered": int(trips.size), "busy_refusals": int(sum(c["busy_refusals"] for c in per_client)),
        "other_failures": len(failures), "failure_examples": failures[:5],
        "round_trip_ms": {"p50": round(float(np.percentile(trips, 50)), 2), "p99": round(float(np.percentile(trips, 99)), 2),
                          "max": round(float(trips.max()), 2)},
        "server_rss_mb": {"start": memory_start, "end": memory_end}, "server_alive_at_end": alive,
        "seconds": round(seconds, 1),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.with_suffix(".json").write_text(json.dumps(result, indent=2))
    table = "\n".join([
        "# `lego-min serve` soak: two clients, bounded loop, 127.0.0.1",
        "",
        f"`{result['command']}`",
        "",
        "| clients x requests | answered | busy refusals (one line each) | other failures | p50 ms | p99 ms | max ms | "
        "server RSS start -> end (MB) | seconds |",
        "|---|---:|---:|---:|---:|---:|---:|---|---:|",
        f"| {args.clients} x {args.requests} | {result['answered']} | {result['busy_refusals']} | {len(failures)} | "
        f"{result['round_trip_ms']['p50']} | {result['round_trip_ms']['p99']} | {result['round_trip_ms']['max']} | "
        f"{memory_start} -> {memory_end} | {result['seconds']} |",
        "",
        "The server serves one robot at a time: while one client is in an episode the other is refused in one line and "
        "retries. Measured on this project's 2-core CPU machine, one torch thread for the server.",
        "",
    ])
    args.out.with_suffix(".md").write_text(table)
    print(table)
    return 1 if failures or trips.size < args.clients * args.requests else 0


if __name__ == "__main__":
    raise SystemExit(main())
