"""Run 2 of the paper: Tempo-Match, 30-frame global window, level weights local 0.7 / global 0.3.

``python examples/run2_weights_07_03.py [--motion run] [--steps 10000] ...`` is
``python examples/train.py --config run2 ...`` (see train.py for the flags).
"""

from train import main

CONFIG = "run2"

if __name__ == "__main__":
    main(config=CONFIG, description=__doc__)
