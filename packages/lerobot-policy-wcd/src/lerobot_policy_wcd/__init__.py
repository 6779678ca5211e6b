"""WCD inside LeRobot: ``--policy.type=wcd`` and ``--env.type=wcd_metaworld``.

LeRobot (0.6 and later) imports every installed distribution whose name starts with
``lerobot_policy_`` at start-up (``register_third_party_plugins``), which registers the policy
and the environment here. `lerobot_policy_wcd.core` holds the planner's side and needs no
LeRobot; the other modules are LeRobot's classes around it.
"""

from __future__ import annotations

import importlib.util

__version__ = "0.1.0"

if importlib.util.find_spec("lerobot") is not None:
    from lerobot_policy_wcd.configuration_wcd import WCDConfig
    from lerobot_policy_wcd.env_wcd import WCDMetaWorldEnv

    __all__ = ["WCDConfig", "WCDMetaWorldEnv", "__version__"]
else:
    __all__ = ["__version__"]
