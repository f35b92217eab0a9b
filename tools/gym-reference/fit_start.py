#!/usr/bin/env python3
"""Fits stride's start state (common/src/env/start.rs) to Gymnasium's post-reset states.

Reads common/data/gym-reference/start_states.json (written by record.py): for 300 seeds the
initial push and the 30 body values after reset. Every value is fitted by least squares as a
quadratic in the push, value = c0 + c1 * push + c2 * push**2, and the table is printed as the
Rust constant START_FIT, with the largest residual of each value.

Usage: python fit_start.py [--data FILE]
"""

import argparse
import json
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT = os.path.join(HERE, "..", "..", "common", "data", "gym-reference", "start_states.json")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=DEFAULT)
    args = parser.parse_args()
    data = json.load(open(args.data))
    push = np.array([s["push"] for s in data["starts"]])
    state = np.array([s["state"] for s in data["starts"]])
    print("pub(crate) const START_FIT: [[f64; 3]; 30] = [")
    for j, name in enumerate(data["columns"]):
        c2, c1, c0 = np.polyfit(push, state[:, j], 2)
        resid = np.abs(np.polyval([c2, c1, c0], push) - state[:, j]).max()
        print(f"    [{c0:.9e}, {c1:.9e}, {c2:.9e}], // {name}, max residual {resid:.1e}")
    print("];")


if __name__ == "__main__":
    main()
