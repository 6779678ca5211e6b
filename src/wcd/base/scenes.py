"""Scene names: ``easy``, ``hard``, and ``hard@S``, a hard scene at strength S.

A name's strength scales every range of the hard-scene factors about its neutral value
(`wcd.envs.HardSceneConfig.at_strength`): 0 is the easy scene, 1 the standard hard one, above 1
wider ranges and more distractors. Plain strings, so that configs name scenes without importing
the simulator.
"""

from __future__ import annotations

import math


def scene_strength(scene: str) -> float:
    """The strength of a scene name: ``easy`` 0, ``hard`` 1, ``hard@S`` S (S >= 0)."""
    if scene == "easy":
        return 0.0
    if scene == "hard":
        return 1.0
    if scene.startswith("hard@"):
        try:
            value = float(scene[len("hard@") :])
        except ValueError:
            value = float("nan")
        if math.isfinite(value) and value >= 0:
            return value
    raise ValueError(
        f"scene must be 'easy', 'hard' or 'hard@S' with a strength S >= 0, got {scene!r}"
    )


def scene_name(strength: float) -> str:
    """The canonical name of scene strength `strength` (0 easy, 1 hard, else ``hard@S``)."""
    if not (math.isfinite(strength) and strength >= 0):
        raise ValueError(f"scene strength must be finite and >= 0, got {strength}")
    if strength == 0:
        return "easy"
    return "hard" if strength == 1 else f"hard@{strength:g}"


def canonical_scene(scene: str) -> str:
    """`scene` if it is a scene's one name (``hard@1`` is written ``hard``, ``hard@0`` ``easy``:
    episode seeds follow the name), else a ValueError naming the right one."""
    name = scene_name(scene_strength(scene))
    if name != scene:
        raise ValueError(f"write the scene {scene!r} as {name!r}")
    return scene
