"""Sweep a learned agent's ``assoc_bias`` on validation seeds (the same as ``python -m baselines.calibrate``)."""

import sys

from baselines.calibrate import main

if __name__ == "__main__":
    sys.exit(main(prog="python scripts/calibrate_bias.py"))
