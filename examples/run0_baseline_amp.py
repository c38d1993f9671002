"""Run 0 of the paper: the baseline AMP discriminator (one discriminator on the transition, no hierarchy).

``python examples/run0_baseline_amp.py [--motion run] [--steps 10000] ...`` is
``python examples/train.py --config run0 ...`` (see train.py for the flags).
"""

from train import main

CONFIG = "run0"

if __name__ == "__main__":
    main(config=CONFIG, description=__doc__)
