"""Run 4 of the paper: Tempo-Match with the global window adapted to the motion (60 walk, 45 jog, 30 run).

``python examples/run4_adaptive.py [--motion run] [--steps 10000] ...`` is
``python examples/train.py --config run4 ...`` (see train.py for the flags).
"""

from train import main

CONFIG = "run4"

if __name__ == "__main__":
    main(config=CONFIG, description=__doc__)
