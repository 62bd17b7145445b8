"""Train a learned association policy (the same as ``slam-gym train``); see baselines/train.py."""

import sys

from baselines.train import main

if __name__ == "__main__":
    sys.exit(main())
