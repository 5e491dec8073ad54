"""Where the grid stands: each cell done / partial (frames) / not started, and the time left.

    python recipes/paper/grid_status.py              # the Fig. 5 grid (recipes/grid/fig5.yaml) under results/grid
    python recipes/paper/grid_status.py --grid long_delay  # another grid config: its cells, budget and root
    git add -f $(python recipes/paper/grid_status.py --finished)   # commit the finished cells' files
    git add -f $(python recipes/paper/grid_status.py --grid long_delay --all-finished)  # ... of every grid under that root
    python recipes/paper/grid_status.py --root /tmp/g --seeds 0 --scenarios c-2 r-2 --algorithms bsac sac

The cells (seeds, scenarios, algorithms), the budget, the root and the number of trainings
side by side come from the grid config (``--grid``: a name in recipes/grid/ or a YAML
path); each flag overrides its part.

The estimate takes the mean wall-clock of the last cells finished by this grid
(``--recent``, default 6, by the time their ``eval.json`` was written; imported cells left
out), since the machine's load changes over a grid, and the number of trainings that run
side by side (``--parallel``, the launcher's n_jobs).
"""

from __future__ import annotations


import argparse
from pathlib import Path

from torchrl_teleop.trainers.config import grid_config
from torchrl_teleop.trainers.run_folder import (CONFIG_FILE, EVAL_FILE, METRICS_FILE, POLICY_FILE, TRAIN_METRICS_FILE,
                                                cell_name, folder_state, read_json)

# a finished cell's files to commit; the final policy of every algorithm, since the long-delay
# study evaluates each learned policy of its grid under every mismatch case (SACAS's included)
COMMIT_FILES = (CONFIG_FILE, METRICS_FILE, TRAIN_METRICS_FILE, EVAL_FILE, POLICY_FILE)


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


def all_finished(root: Path) -> list[Path]:
    """The files to commit (:data:`COMMIT_FILES`) of every finished cell under ``root``, whatever
    grid or command trained it: each folder ``<name>-s<seed>`` that holds an ``eval.json``, at any
    depth (``<scenario>/`` or, for a Gymnasium task, ``<env id>/<scenario>/``). A cell trained
    outside its grid's algorithms (``+grid=long_delay algorithm=pbsac``) or by another grid that
    shares the root (``long_delay_pbsac``) is listed too, which ``--finished`` would miss."""
    out = []
    for ev in sorted(Path(root).rglob(EVAL_FILE)):
        if cell_name(ev.parent):
            out += [ev.parent / f for f in COMMIT_FILES if (ev.parent / f).is_file()]
    return out


def status(root: Path, seeds, scenarios, algorithms, total_frames: int = 70_000, parallel: int = 2,
           recent: int = 6, sac: bool = True) -> dict:
    rows, walls = [], []
    frames_left = 0
    for sc, a, s, d in cells(root, seeds, scenarios, algorithms, sac):
        state, frames = folder_state(d)
        wall = None
        if state == "done":
            ev = read_json(d / EVAL_FILE)
            wall = ev.get("wall_s")
            if "imported_from" not in ev and wall:
                walls.append(((d / EVAL_FILE).stat().st_mtime, len(walls), wall))
        else:
            frames_left += total_frames - frames
        rows.append({"scenario": sc, "algorithm": a, "seed": s, "state": state, "frames": frames, "wall_s": wall, "dir": d})
    walls = [w for *_, w in sorted(walls)[-recent:]]
    per_cell = sum(walls) / len(walls) if walls else None
    left_s = None if per_cell is None else per_cell * frames_left / total_frames / parallel
    return {"rows": rows, "per_cell_s": per_cell, "per_cell_n": len(walls), "left_s": left_s}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--grid", default="fig5", help="the grid config: a name in recipes/grid/ or a path to a .yaml")
    p.add_argument("--root", help="the folder of the grid's cells (default: the grid config's run.root)")
    p.add_argument("--seeds", type=int, nargs="+", help="the seeds (default: the grid config's)")
    p.add_argument("--scenarios", nargs="+", help="the delay scenarios (default: the grid config's)")
    p.add_argument("--algorithms", nargs="+",
                   help="the algorithms; sac (delay-free) is one cell per seed (default: the grid config's)")
    p.add_argument("--total-frames", type=int, help="each cell's budget (default: the grid config's)")
    p.add_argument("--parallel", type=int, help="trainings side by side (default: the grid's launcher n_jobs)")
    p.add_argument("--recent", type=int, default=6, help="estimate from the last N finished cells")
    p.add_argument("--finished", action="store_true", help="print the finished cells' files to commit, nothing else")
    p.add_argument("--all-finished", action="store_true",
                   help="print the files to commit of every finished cell under the root, of whatever grid, nothing else")
    args = p.parse_args(argv)
    if args.recent < 1:
        raise SystemExit(f"--recent must be >= 1, got {args.recent}")
    try:
        g = grid_config(args.grid)
    except ValueError as e:
        raise SystemExit(f"--grid {e}")
    if args.all_finished:
        files = all_finished(Path(args.root or g["root"]))
        print("\n".join(str(f) for f in files))
        return files
    algorithms, sac = g["algorithms"], g["sac"]
    if args.algorithms is not None:
        algorithms = [a for a in args.algorithms if a != "sac"]
        sac = sac or "sac" in args.algorithms
    args.total_frames = args.total_frames or g["total_frames"]
    args.parallel = args.parallel or g["parallel"]
    st = status(Path(args.root or g["root"]), args.seeds or g["seeds"], args.scenarios or g["scenarios"], algorithms,
                args.total_frames, args.parallel, args.recent, sac)
    if args.finished:
        for r in st["rows"]:
            if r["state"] == "done":
                files = [r["dir"] / f for f in COMMIT_FILES if (r["dir"] / f).exists()]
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
