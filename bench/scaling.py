"""How learning grows with the number of tracks N and of frames T (issue 25).

For every N in ``--n`` and T in ``--t`` (default {500, 1000, 3000, 10000} x {100, 200, 400}; ``--quick``:
{500, 1000, 3000} x {100, 200}): synthetic tracks as bench.structure's speed section builds them (a 7-body
serial chain, 2 mm noise, 10% dropouts) written to a tracks file, then, each in its own process so that its peak
RSS is its own:
- ``obik learn --tracks`` as a user runs it (start-up, learning, the model and its report written): wall seconds
  and peak RSS (``os.wait4``);
- ``learn()`` alone, timed in-process after a warm-up: the learning itself, without start-up and report;
- the floor: bench.structure's plain one-core NaN-aware streaming median and MAD over the same pairwise distances.
Then the growth exponents: a least-squares fit of ``log y = c + a log N + b log T`` for each measure. Prints the
JSON on stdout and a short table on stderr. Run: ``python -m bench.scaling [--quick]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

FULL_N, FULL_T = (500, 1000, 3000, 10000), (100, 200, 400)
QUICK_N, QUICK_T = (500, 1000, 3000), (100, 200)
MEASURES = ("cli_s", "learn_s", "floor_s", "cli_peak_rss_mb", "learn_peak_rss_mb")


def child(*args: str) -> dict[str, Any]:
    """The JSON line a ``python -m bench.scaling --child ...`` process prints."""
    done = subprocess.run([sys.executable, "-m", "bench.scaling", "--child", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"bench.scaling --child {' '.join(args)} failed: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _cli(tracks: Path, out: Path) -> tuple[float, float]:
    """Wall seconds and peak RSS (MB) of ``obik learn --tracks TRACKS --out OUT`` in its own process."""
    with tempfile.TemporaryFile() as err:
        t = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "learn", "--tracks", str(tracks), "--out", str(out)],
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
        _, status, usage = os.wait4(proc.pid, 0)  # this process's own rusage, not the largest child's so far
        wall = time.perf_counter() - t
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            err.seek(0)
            raise RuntimeError(f"obik learn failed ({proc.returncode}): {err.read().decode()[-2000:]}")
    return wall, usage.ru_maxrss / 1024


def _child_main(args: list[str]) -> None:
    """``--child make N T PATH`` | ``--child learn PATH`` | ``--child floor PATH``: one JSON line on stdout."""
    from bench.synthetic import median_mad_floor, synthetic_tracks
    from shared.tracks import load_tracks, save_tracks

    what, rest = args[0], args[1:]
    if what == "make":
        n, frames, path = int(rest[0]), int(rest[1]), Path(rest[2])
        save_tracks(path, synthetic_tracks(n, frames, 7, np.random.default_rng(0)))
        print(json.dumps({"made": str(path)}))
        return
    tracks = load_tracks(Path(rest[0]))
    t = time.perf_counter()
    if what == "floor":
        median_mad_floor(tracks)
        print(json.dumps({"seconds": time.perf_counter() - t}))
        return
    from services.structure.learn import learn

    learn(synthetic_tracks(200, 50, 3, np.random.default_rng(1)))  # warm: numba's cache, first calls
    t = time.perf_counter()
    learned = learn(tracks)
    seconds = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"seconds": seconds, "peak_rss_mb": rss, "bodies": len(learned.bodies)}))


def fit_exponents(rows: list[dict[str, Any]], key: str) -> dict[str, float] | None:
    """``a`` (in N) and ``b`` (in T) of ``y = c N^a T^b`` by least squares in logs; None with too few points."""
    pts = [(r["n"], r["t"], r[key]) for r in rows if r.get(key)]
    if len({p[0] for p in pts}) < 2 or len({p[1] for p in pts}) < 2:
        return None
    A = np.array([[1.0, np.log(n), np.log(t)] for n, t, _ in pts])
    y = np.log([v for _, _, v in pts])
    coef = np.linalg.lstsq(A, y, rcond=None)[0]
    return {"n": float(coef[1]), "t": float(coef[2])}


def measure(ns: tuple[int, ...], ts: tuple[int, ...], tmp: Path) -> list[dict[str, Any]]:
    rows = []
    warm = tmp / "warm.npz"
    child("make", "300", "60", str(warm))
    _cli(warm, tmp / "warm_model")  # numba's cache filled before anything is timed
    for n in ns:
        for frames in ts:
            path = tmp / f"tracks_{n}_{frames}.npz"
            child("make", str(n), str(frames), str(path))
            cli_s, cli_rss = _cli(path, tmp / f"model_{n}_{frames}")
            inner = child("learn", str(path))
            floor = child("floor", str(path))["seconds"]
            row = {
                "n": n,
                "t": frames,
                "cli_s": cli_s,
                "learn_s": inner["seconds"],
                "floor_s": floor,
                "cli_over_floor": cli_s / floor,
                "learn_over_floor": inner["seconds"] / floor,
                "cli_peak_rss_mb": cli_rss,
                "learn_peak_rss_mb": inner["peak_rss_mb"],
                "bodies": inner["bodies"],
            }
            sys.stderr.write(json.dumps(row) + "\n")
            path.unlink()
            rows.append(row)
    return rows


def table(rows: list[dict[str, Any]], exponents: dict[str, Any]) -> str:
    lines = [
        "| N | T | obik learn s | / floor | learn() s | / floor | floor s | peak RSS MB (CLI / learn()) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['n']} | {r['t']} | {r['cli_s']:.2f} | {r['cli_over_floor']:.2f}x | {r['learn_s']:.2f} | "
            f"{r['learn_over_floor']:.2f}x | {r['floor_s']:.2f} | {r['cli_peak_rss_mb']:.0f} / "
            f"{r['learn_peak_rss_mb']:.0f} |"
        )
    shown = ", ".join(f"{k} N^{v['n']:.2f} T^{v['t']:.2f}" for k, v in exponents.items() if v)
    return "\n".join(lines) + f"\n\ngrowth: {shown}\n"


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        _child_main(sys.argv[2:])
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help=f"N in {QUICK_N}, T in {QUICK_T}")
    ap.add_argument("--n", type=int, nargs="*")
    ap.add_argument("--t", type=int, nargs="*")
    args = ap.parse_args()
    ns = tuple(args.n or (QUICK_N if args.quick else FULL_N))
    ts = tuple(args.t or (QUICK_T if args.quick else FULL_T))
    from bench.summary import machine

    with tempfile.TemporaryDirectory() as tmp:
        rows = measure(ns, ts, Path(tmp))
    exponents = {k: fit_exponents(rows, k) for k in MEASURES}
    print(json.dumps({"benchmark": "scaling", "machine": machine(), "rows": rows, "exponents": exponents}, indent=2))
    sys.stderr.write("\n" + table(rows, exponents))


if __name__ == "__main__":
    main()
