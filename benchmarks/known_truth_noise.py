"""How much of the known truth's one rollout per route is the car's hidden behaviour?

The known-truth alternatives (model/data/simulate.py) are one rollout per open route with the car's own hidden
behaviour: its IDM target speed (spawn speed x U(0.9, 1.2)) and IDM exponent (U(3.5, 4.5)), which no recording
shows. A predictor sees only the history, so to it the rollout along a route is one draw among many. This simulates
forked test recordings as `cuae data simulate --known-truth` does and rolls every forked route out N more times with
the hidden behaviour drawn again (`redraw_hidden`; same scene, same later arrivals), then reports per scenario:

- how far the redrawn 3-s endpoints lie from the known truth's (median, p90, share beyond the recall radius);
- the route-oracle ceiling: a predictor that knows the route and every state but the hidden behaviour, with k modes
  on the route placed where the most redrawn endpoints lie within the radius (chosen on the N redraws), covers the
  known truth's endpoint within the radius this often. The route recall of `benchmarks.known_truth` counts the same
  cover (2 m FDE), so a row with about k modes per route that is blind to the hidden behaviour cannot expect more
  (one that reads it from the history, see `revealed`, can).

Routes with conditional probability >= 0.1 count, as in route recall. The redraws come from the spawn priors, not
from what the car's history shows: `revealed` is the share of forked cars already driving within 3 % of their own
target speed at t0 (a car cruising at it shows it), and `--redraw target_speed` / `--redraw delta` draws only one of
the two again, to see which of them the spread comes from.

    python -m benchmarks.known_truth_noise [--quick] [--minutes M --seed S --redraws N --redraw WHICH]
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from benchmarks.common import environment, write_result
from model.data.simulate import HIDDEN, SCENARIOS, forked_test_recording

ELIGIBLE_P = 0.1
REVEALED_GAP = 0.03  # a car within this share of its own target speed at t0 shows it in its history
MOVING_MPS = 0.5  # cars whose target speed is below this (told to stop) say nothing about the prior


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=2.0, help="simulated minutes per scenario (last 30 s forked)")
    p.add_argument("--seed", type=int, default=13, help="default 13: the validation simulation, never the test one")
    p.add_argument("--recording-s", type=float, default=30.0)
    p.add_argument("--stride", type=int, default=20, help="t0 grid of the forked samples (frames)")
    p.add_argument("--redraws", type=int, default=8, help="rollouts per forked route with the hidden behaviour redrawn")
    p.add_argument("--radius-m", type=float, default=2.0, help="cover radius at 3 s (route recall's 2 m)")
    p.add_argument("--redraw", choices=["both", *HIDDEN], default="both",
                   help="which hidden parameters to draw again (default both, as `simulate --redraws` does)")
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    p.add_argument("--quick", action="store_true", help="15 s of intersection traffic, 3 redraws (~20 s)")
    p.add_argument("--name", default=None, help="results name (default known_truth_noise[_quick])")
    args = p.parse_args(argv)
    if args.quick:
        args.minutes, args.recording_s, args.redraws, args.scenarios = 0.25, 7.5, 3, ["intersection"]
    if args.redraws < 1 or args.radius_m <= 0 or args.minutes <= 0:
        p.error("--redraws must be >= 1, --radius-m and --minutes > 0")
    unknown = sorted(set(args.scenarios) - set(SCENARIOS))
    if unknown:
        p.error(f"--scenarios: unknown {unknown} (choose from {list(SCENARIOS)})")
    return args


def oracle_cover(truth_xy: np.ndarray, redrawn_xy: np.ndarray, k: int, radius_m: float) -> bool:
    """Whether k centres chosen among the redrawn endpoints (N, 2), those covering the most of them within
    `radius_m` (exhaustive; ties to the first), cover the known truth's endpoint `truth_xy` (2,)."""
    dist = np.linalg.norm(redrawn_xy[:, None] - redrawn_xy[None], axis=-1) <= radius_m  # (N, N): j covers i
    best = max(itertools.combinations(range(len(redrawn_xy)), min(k, len(redrawn_xy))),
               key=lambda c: int(dist[:, list(c)].any(1).sum()))
    return bool((np.linalg.norm(redrawn_xy[list(best)] - truth_xy, axis=-1) <= radius_m).any())


def route_entries(alternatives: list[dict]) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """(known-truth endpoint (2,), redrawn endpoints (N, 2), whether it is the sample's only forked route) per
    forked route with p >= ELIGIBLE_P."""
    out = []
    for a in alternatives:
        prob = dict(zip(a["routes"], a["prob"], strict=True))
        for r, redrawn in a["redrawn"].items():
            if prob[r] >= ELIGIBLE_P:
                out.append((np.asarray(a["futures"][r])[-1, :2], np.asarray(redrawn)[:, -1, :2],
                            len(a["redrawn"]) == 1))
    return out


def summarise(entries: list[tuple[np.ndarray, np.ndarray, bool]], radius_m: float, ks=(1, 2, 3),
              split: bool = True) -> dict:
    """Spread of the redrawn endpoints around the known truth's and the route-oracle ceilings; with `split` also
    for the samples with one forked route (`single_route`) and for the routes of the others (`multi_route`)."""
    if not entries:
        return {"routes": 0}
    d = np.concatenate([np.linalg.norm(red - truth, axis=-1) for truth, red, _ in entries])
    out = {"routes": len(entries), "redraws": int(d.size),
           "endpoint_shift_median_m": float(np.median(d)), "endpoint_shift_p90_m": float(np.quantile(d, 0.9)),
           "share_beyond_radius": float((d > radius_m).mean()),
           "oracle_recall": {str(k): float(np.mean([oracle_cover(t, r, k, radius_m) for t, r, _ in entries]))
                             for k in ks}}
    if split:
        for key, single in (("single_route", True), ("multi_route", False)):
            out[key] = summarise([e for e in entries if e[2] == single], radius_m, ks, split=False)
    return out


def revealed(alternatives: list[dict]) -> dict:
    """Share of the forked cars (target speed >= MOVING_MPS) driving within REVEALED_GAP of their own target speed
    at t0, and the median relative gap."""
    gaps = [abs(h["speed_mps"] - h["target_speed_mps"]) / h["target_speed_mps"]
            for h in (a["hidden"] for a in alternatives) if h["target_speed_mps"] >= MOVING_MPS]
    if not gaps:
        return {"cars": 0}
    return {"cars": len(gaps), "share_at_target_speed": float(np.mean(np.asarray(gaps) < REVEALED_GAP)),
            "speed_gap_median": float(np.median(gaps))}


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    start = time.perf_counter()
    which = HIDDEN if args.redraw == "both" else (args.redraw,)
    by_scenario, everything, all_alts = {}, [], []
    for k, name in enumerate(args.scenarios):
        t0 = time.perf_counter()
        alts = forked_test_recording(name, k, args.minutes, args.seed, args.recording_s, args.stride, args.redraws,
                                     which=which)
        entries = route_entries(alts)
        everything += entries
        all_alts += alts
        by_scenario[name] = {**summarise(entries, args.radius_m), "revealed": revealed(alts),
                             "forked_samples": len(alts), "seconds": round(time.perf_counter() - t0, 1)}
        print(f"[known_truth_noise] {name}: {by_scenario[name]}", flush=True)
    result = {"quick": args.quick, "simulation": {"minutes": args.minutes, "seed": args.seed,
                                                  "recording_s": args.recording_s, "stride": args.stride,
                                                  "scenarios": args.scenarios},
              "redraws": args.redraws, "redrawn": list(which), "radius_m": args.radius_m, "eligible_p": ELIGIBLE_P,
              "hidden_behaviour": "IDM target speed = spawn speed x U(0.9, 1.2), IDM exponent DELTA ~ U(3.5, 4.5)",
              "scenarios": by_scenario, "all": summarise(everything, args.radius_m),
              "revealed": {**revealed(all_alts), "gap": REVEALED_GAP},
              "wall_s": round(time.perf_counter() - start, 1), "environment": environment()}
    write_result(args.name or ("known_truth_noise_quick" if args.quick else "known_truth_noise"), result)
    return result


if __name__ == "__main__":
    main()
