"""BPQL's published curves as numbers: reads the mean curves of ``figures/plot.png`` of
jangwonkim-cocel/BPQL (total delay 9: d_o = 5, d_a = 4) off the image's pixels.

    python recipes/paper/bpql_reference.py PATH/TO/BPQL/figures/plot.png --out results/gym_benchmark/bpql_reference.json

How it reads: each panel's axes are located by their light-gray grid lines (pixel columns and
rows that are gray along most of the panel), which give the pixel of every tick; the value
of a curve at step s is the median row of the pixels of the curve's colour (matplotlib's
tab:red for BPQL, tab:green for Augmented SAC, tab:orange for Delayed-SAC) in the three
pixel columns at s, mapped back through the ticks. One pixel is about 3,350 env steps and 30
return on HalfCheetah, 870 steps and 5 return on InvertedPendulum; where the curves overlap
(InvertedPendulum at 1000) the colour drawn last wins. The shaded min-max bands are not
read. The grid positions below were measured on the image at commit 5ae799e (1130 x 641
pixels); another image raises an error rather than reading wrong numbers.
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path

import numpy as np


SIZE = (1130, 641)
#: Per panel: x pixel of step 0 and pixels per step, y pixel of value 0 and pixels per unit,
#: the rows of the axes, and the grid lines that fixed them (checked on the image).
PANELS = {
    "HalfCheetah-v5": {"source_panel": "HalfCheetah-v3", "x0": 61.0, "x_scale": 59.7 / 200_000,
                       "y0": 303.5, "y_scale": 33.27 / 1000, "rows": (75, 330),
                       "grid_cols": [61, 120, 180, 240, 299, 359], "grid_rows": [104, 137, 170, 204, 236, 270, 303],
                       "steps": list(range(30_000, 200_001, 10_000))},
    "InvertedPendulum-v5": {"source_panel": "InvertedPendulum-v2", "x0": 408.5, "x_scale": 57.5 / 50_000,
                            "y0": 591.5, "y_scale": 38.5 / 200, "rows": (376, 610),
                            "grid_cols": [466, 523, 581, 638, 696], "grid_rows": [437, 475, 514, 552, 591],
                            "steps": list(range(30_000, 150_001, 10_000))},
}
COLOURS = {"BPQL": lambda r, g, b: (r > 170) & (g < 100) & (b < 100),
           "Augmented SAC": lambda r, g, b: (g > 120) & (r < 110) & (b < 110),
           "Delayed-SAC": lambda r, g, b: (r > 220) & (g > 95) & (g < 170) & (b < 80)}


def _gray(im):
    r, g, b = im[..., 0], im[..., 1], im[..., 2]
    return (abs(r - g) < 10) & (abs(g - b) < 10) & (r > 150) & (r < 240)


def read(path: Path) -> dict:
    from PIL import Image

    img = Image.open(path).convert("RGB")
    if img.size != SIZE:
        raise ValueError(f"{path} is {img.size[0]} x {img.size[1]} pixels; this reader knows BPQL's plot.png of "
                         f"{SIZE[0]} x {SIZE[1]} (commit 5ae799e)")
    im = np.asarray(img).astype(int)
    gray = _gray(im)
    out = {}
    for env_id, p in PANELS.items():
        top, bottom = p["rows"]
        for c in p["grid_cols"]:
            if gray[top:bottom, c - 1:c + 2].mean(0).max() < 0.3:
                raise ValueError(f"{path}: no grid line at column {c} of the {p['source_panel']} panel: not the image "
                                 "this reader was measured on")
        curves = {}
        for name, colour in COLOURS.items():
            mask = colour(im[..., 0], im[..., 1], im[..., 2])
            vals = {}
            for s in p["steps"]:
                x = int(round(p["x0"] + s * p["x_scale"]))
                ys = np.nonzero(mask[top:bottom, x - 1:x + 2].any(1))[0]
                vals[str(s)] = None if ys.size == 0 else round(float((p["y0"] - (top + np.median(ys))) / p["y_scale"]), 1)
            curves[name] = vals
        out[env_id] = {"source_panel": p["source_panel"], "curves": curves}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("image", type=Path, help="figures/plot.png of jangwonkim-cocel/BPQL")
    ap.add_argument("--out", type=Path, default=None, help="write the numbers here (JSON)")
    args = ap.parse_args(argv)
    data = {"source": "jangwonkim-cocel/BPQL figures/plot.png (commit 5ae799e, MIT licence), 'Delayed timesteps=9'",
            "sha256": hashlib.sha256(args.image.read_bytes()).hexdigest(),
            "method": __doc__.split("How it reads: ", 1)[1].split("\n\n")[0].replace("\n", " "),
            "note": "their runs: gym v3 / v2 tasks with mujoco_py; ours: Gymnasium v5 with mujoco",
            "envs": read(args.image)}
    if args.out:
        from torchrl_teleop.files import atomic_write_json

        args.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(data, args.out)
    for env_id, d in data["envs"].items():
        for name, vals in d["curves"].items():
            print(f"{env_id:<20} {name:<14} " + " ".join(f"{int(k) // 1000}k:{v}" for k, v in vals.items()))
    return data


if __name__ == "__main__":
    main()
