#!/usr/bin/env python3
"""Simulation benchmark (same as ``wpcanode bench sim``): prints a table and writes JSON.

python tools/bench_sim.py --device cuda:0 --json bench_sim.json
"""

import sys

from wpcanode.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "sim", *sys.argv[1:]]))
