"""Character models built from character files at run time.

=============================  ==================================================================
module                         what it holds
=============================  ==================================================================
:mod:`~.deepmimic_builder`     a MuJoCo model of a DeepMimic character (``humanoid3d.txt`` and its
                               controller file): :func:`~.deepmimic_builder.build_deepmimic_mjcf`
:mod:`~.deepmimic_clips`       DeepMimic clips on that model without retargeting:
                               :func:`~.deepmimic_clips.map_deepmimic_motion`,
                               :func:`~.deepmimic_clips.mapping_fidelity`
=============================  ==================================================================

The characters themselves are data (:class:`~sb3_tempo.character.CharacterSpec`); their specs name
the builders here by ``model_factory`` and ``motion_loader``. This layer sits above
:mod:`sb3_tempo.motion` (it makes clips); the motion layer never imports it.
"""
