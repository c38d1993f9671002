"""Run 1 of the paper: Tempo-Match with a fixed 30-frame global window (weights 0.5 / 0.5).

``python examples/run1_fixed30.py [--motion run] [--steps 10000] ...`` is
``python examples/train.py --config run1 ...`` (see train.py for the flags).
"""

from train import main

CONFIG = "run1"

if __name__ == "__main__":
    main(config=CONFIG, description=__doc__)
