"""Import an SB3 algorithm class by name: the one place recipes and saved runs both go through.

A recipe names its algorithm as ``"module:Class"`` (``"stable_baselines3:SAC"``,
``"sb3_contrib:CrossQ"``); a saved ``run.json`` may hold a bare class name (``"SAC"``, ``"TQC"``),
which is looked up in :data:`ALGORITHM_PACKAGES` in order.
"""

from __future__ import annotations

import importlib

#: Packages a bare algorithm name is looked up in, in order.
ALGORITHM_PACKAGES = ("stable_baselines3", "sb3_contrib")
#: What ``pip install`` brings each optional algorithm package.
ALGORITHM_EXTRAS = {"sb3_contrib": "pip install sb3-contrib"}


def import_algorithm(name: str) -> type:
    """The algorithm class ``name`` names (``"module:Class"``, or a bare class name of one of
    :data:`ALGORITHM_PACKAGES`); a ``ValueError`` with one line saying what is missing otherwise.

    :param name: ``"module:Class"`` or ``"Class"``.
    """
    module_name, _, class_name = str(name).rpartition(":")
    if not class_name:
        raise ValueError(f"{name!r} names no class; expected 'module:Class', e.g. 'stable_baselines3:SAC'")
    if module_name:
        package = module_name.split(".")[0]
        try:
            module = importlib.import_module(module_name)
        except ImportError:
            extra = ALGORITHM_EXTRAS.get(package, f"pip install {package}")
            raise ValueError(f"{name} needs the {package} package, which is not installed; {extra}") from None
        algorithm = getattr(module, class_name, None)
        if not _is_algorithm(algorithm):
            raise ValueError(f"{module_name} has no algorithm class {class_name!r}")
        return algorithm
    for package in ALGORITHM_PACKAGES:
        try:
            algorithm = getattr(importlib.import_module(package), class_name, None)
        except ImportError:
            continue
        if _is_algorithm(algorithm):
            return algorithm
    searched = " or ".join(f"{package}'s" for package in ALGORITHM_PACKAGES)
    raise ValueError(f"{class_name!r} is not one of {searched} algorithms (of those installed)")


def _is_algorithm(candidate: object) -> bool:
    return isinstance(candidate, type) and hasattr(candidate, "load")


__all__ = ["ALGORITHM_EXTRAS", "ALGORITHM_PACKAGES", "import_algorithm"]
