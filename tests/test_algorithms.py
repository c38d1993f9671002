"""sb3_tempo.algorithms: the one import of an algorithm by name (recipes and saved runs)."""

import pytest
from stable_baselines3 import SAC

from sb3_tempo.algorithms import import_algorithm


def test_module_and_bare_names_give_the_class():
    assert import_algorithm("stable_baselines3:SAC") is SAC
    assert import_algorithm("SAC") is SAC
    contrib = pytest.importorskip("sb3_contrib")
    assert import_algorithm("CrossQ") is contrib.CrossQ
    assert import_algorithm("sb3_contrib.crossq.crossq:CrossQ") is contrib.CrossQ


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("no_such_package:SAC", "no_such_package:SAC needs the no_such_package package, which is not installed; pip install no_such_package"),
        ("stable_baselines3:NoSuchClass", "stable_baselines3 has no algorithm class 'NoSuchClass'"),
        ("stable_baselines3.common.vec_env:DummyVecEnv", "has no algorithm class 'DummyVecEnv'"),
        ("NoSuchAlgorithm", "'NoSuchAlgorithm' is not one of stable_baselines3's or sb3_contrib's algorithms"),
        ("stable_baselines3:", "names no class"),
    ],
)
def test_what_is_missing_is_named_in_one_line(name, message):
    with pytest.raises(ValueError, match=message) as error:
        import_algorithm(name)
    assert "\n" not in str(error.value)
