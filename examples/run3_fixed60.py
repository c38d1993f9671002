"""Run 3 of the paper: Tempo-Match with a fixed 60-frame global window (weights 0.5 / 0.5).

``python examples/run3_fixed60.py [--motion run] [--steps 10000] ...`` is
``python examples/train.py --config run3 ...`` (see train.py for the flags).
"""

from train import main

CONFIG = "run3"

if __name__ == "__main__":
    main(config=CONFIG, description=__doc__)
