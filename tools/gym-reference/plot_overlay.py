#!/usr/bin/env python3
"""Draws stride's and Gymnasium's trajectories over each other (docs/env-fidelity-*.png).

Reads the CSV written by `cargo run --release -p stride-common --example fidelity --
--overlay FILE` (both simulators' hull angle, hull height, joint angles and contact flags
for seeds 0-2 of every script) and writes one PNG per script into the output folder.

Usage: python plot_overlay.py OVERLAY.csv [--out docs] [--steps 100]
"""

import argparse
import csv
import os
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PANELS = [
    ("hull_angle", "hull angle (rad)"),
    ("hull_y", "hull y (m)"),
    ("hip0", "hip 0 (rad)"),
    ("knee0", "knee 0 (rad)"),
    ("contact0", "leg 0 contact"),
]
COLOURS = {"gymnasium": "tab:blue", "stride": "tab:orange"}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("overlay")
    parser.add_argument("--out", default="docs")
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    runs = defaultdict(list)
    with open(args.overlay) as f:
        for row in csv.DictReader(f):
            runs[(row["script"], int(row["seed"]), row["sim"])].append(row)
    scripts = sorted({k[0] for k in runs})
    for script in scripts:
        seeds = sorted({k[1] for k in runs if k[0] == script})
        fig, axes = plt.subplots(len(PANELS), len(seeds), figsize=(4 * len(seeds), 9), sharex=True)
        for c, seed in enumerate(seeds):
            for sim in ("gymnasium", "stride"):
                rows = runs.get((script, seed, sim), [])[: args.steps + 1]
                steps = [int(r["step"]) for r in rows]
                for p, (key, label) in enumerate(PANELS):
                    ax = axes[p][c]
                    ax.plot(steps, [float(r[key]) for r in rows], color=COLOURS[sim], label=sim, lw=1.2)
                    if c == 0:
                        ax.set_ylabel(label)
            axes[0][c].set_title(f"{script}, seed {seed}")
            axes[-1][c].set_xlabel("step")
        axes[0][0].legend(loc="best", fontsize=8)
        fig.tight_layout()
        path = os.path.join(args.out, f"env-fidelity-{script}.png")
        fig.savefig(path, dpi=80)
        plt.close(fig)
        print(path)


if __name__ == "__main__":
    main()
