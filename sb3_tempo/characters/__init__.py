"""Character models built from character files at run time.

=============================  ==================================================================
module                         what it holds
=============================  ==================================================================
:mod:`~.deepmimic_builder`     a MuJoCo model of a DeepMimic character (``humanoid3d.txt`` and its
                               controller file): :func:`~.deepmimic_builder.build_deepmimic_mjcf`
=============================  ==================================================================

The characters themselves are data (:class:`~sb3_tempo.character.CharacterSpec`); their specs name
the builders here by ``model_factory``.
"""
