"""Where the grid stands: each cell done / partial (frames) / not started, and the time left.

    python recipes/grid_status.py                    # the Fig. 5 grid under results/grid
    git add -f $(python recipes/grid_status.py --finished)   # commit the finished cells' files
    python recipes/grid_status.py --root /tmp/g --seeds 0 --scenarios c-2 r-2 --algorithms bsac sac

The estimate takes the mean wall-clock of the last cells finished by this grid
(``--recent``, default 6, by the time their ``eval.json`` was written; imported cells left
out), since the machine's load changes over a grid, and the number of trainings that run
side by side (``--parallel``, the launcher's n_jobs).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchrl_teleop.run_folder import folder_state, read_json

SCENARIOS = ["c-2", "c-4", "c-6", "c-8", "r-2", "r-4", "r-6", "r-8"]
ALGORITHMS = ["bsac", "sacas", "mapping"]
COMMIT_FILES = ("config.yaml", "metrics.csv", "train_metrics.csv", "eval.json")


def cells(root: Path, seeds, scenarios, algorithms, sac: bool = True):
    """(scenario, algorithm, seed, folder) of every cell, in the grid's order (seed first)."""
    out = []
    for s in seeds:
        for sc in scenarios:
            for a in algorithms:
                out.append((sc, a, s, root / sc / f"{a}-s{s}"))
        if sac:
            out.append(("none", "sac", s, root / "none" / f"sac-s{s}"))
    return out


def status(root: Path, seeds, scenarios, algorithms, total_frames: int = 70_000, parallel: int = 2,
           recent: int = 6) -> dict:
    rows, walls = [], []
    frames_left = 0
    for sc, a, s, d in cells(root, seeds, scenarios, algorithms):
        state, frames = folder_state(d)
        wall = None
        if state == "done":
            ev = read_json(d / "eval.json")
            wall = ev.get("wall_s")
            if "imported_from" not in ev and wall:
                walls.append(((d / "eval.json").stat().st_mtime, len(walls), wall))
        else:
            frames_left += total_frames - frames
        rows.append({"scenario": sc, "algorithm": a, "seed": s, "state": state, "frames": frames, "wall_s": wall, "dir": d})
    walls = [w for *_, w in sorted(walls)[-recent:]]
    per_cell = sum(walls) / len(walls) if walls else None
    left_s = None if per_cell is None else per_cell * frames_left / total_frames / parallel
    return {"rows": rows, "per_cell_s": per_cell, "per_cell_n": len(walls), "left_s": left_s}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--root", default="results/grid")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--scenarios", nargs="+", default=SCENARIOS)
    p.add_argument("--algorithms", nargs="+", default=ALGORITHMS)
    p.add_argument("--total-frames", type=int, default=70_000)
    p.add_argument("--parallel", type=int, default=2)
    p.add_argument("--recent", type=int, default=6, help="estimate from the last N finished cells (default 6)")
    p.add_argument("--finished", action="store_true", help="print the finished cells' files to commit, nothing else")
    args = p.parse_args(argv)
    if args.recent < 1:
        raise SystemExit(f"--recent must be >= 1, got {args.recent}")
    st = status(Path(args.root), args.seeds, args.scenarios, args.algorithms, args.total_frames, args.parallel,
                args.recent)
    if args.finished:
        for r in st["rows"]:
            if r["state"] == "done":
                files = [r["dir"] / f for f in COMMIT_FILES if (r["dir"] / f).exists()]
                if r["algorithm"] == "bsac" and (r["dir"] / "policy.pt").exists():
                    files.append(r["dir"] / "policy.pt")
                print("\n".join(str(f) for f in files))
        return st
    word = {"done": "done", "partial": "partial", "empty": "not started"}
    for r in st["rows"]:
        extra = f"{r['frames']} frames" if r["state"] == "partial" else ""
        if r["state"] == "done" and r["wall_s"]:
            extra = f"{r['wall_s'] / 60:.1f} min"
        print(f"{r['scenario']:>5} {r['algorithm']:>8} s{r['seed']}  {word[r['state']]:<12} {extra}")
    n = {k: sum(r["state"] == k for r in st["rows"]) for k in word}
    print(f"\n{n['done']} done, {n['partial']} partial, {n['empty']} not started, of {len(st['rows'])} cells")
    if st["left_s"] is not None:
        print(f"about {st['per_cell_s'] / 60:.0f} min per cell (the last {st['per_cell_n']} finished); about {st['left_s'] / 3600:.1f} h left "
              f"with {args.parallel} side by side")
    else:
        print("no cell finished by this grid yet: no estimate of the time left")
    return st


if __name__ == "__main__":
    main()
