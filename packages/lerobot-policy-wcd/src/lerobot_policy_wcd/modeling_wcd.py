"""`WCDPolicy`: LeRobot's `PreTrainedPolicy` over `lerobot_policy_wcd.core.LeRobotPlanner`."""

from __future__ import annotations

import json
from typing import Any

import torch
from lerobot.policies.pretrained import PreTrainedPolicy

from lerobot_policy_wcd.configuration_wcd import WCDConfig
from lerobot_policy_wcd.core import LeRobotPlanner, task_resolver


def lerobot_task_descriptions() -> dict[str, str]:
    """LeRobot's Meta-World task descriptions (name-v3 -> text), the ``task`` its env sends."""
    try:
        from lerobot.envs.metaworld import TASK_DESCRIPTIONS
    except ImportError:  # LeRobot without its metaworld extra
        return {}
    return dict(TASK_DESCRIPTIONS)


def load_backbone(backbone: str, device: str | None = None) -> Any:
    """The World Action Model `WCDConfig.backbone` names: the shipped reference TinyWAM
    (``reference``), a shipped TinyWAM by name, a TinyWAM run folder, or a LeRobot LingBot-VA
    checkpoint folder (its config.json of type ``lingbot_va``; served in the robot's units from
    the checkpoint's action quantiles)."""
    from wcd.wam.tiny import load_model
    from wcd.wam.tiny.checkpoint import checkpoint_dir

    if backbone == "reference":
        return load_model(None)
    config = checkpoint_dir(backbone) / "config.json"  # a shipped name is its folder
    if not config.exists():
        raise FileNotFoundError(f"the backbone {backbone!r} is no folder with a config.json")
    if json.loads(config.read_text()).get("type") == "lingbot_va":
        from wcd.wam.lingbot.lerobot import lingbot_from_lerobot_checkpoint

        return lingbot_from_lerobot_checkpoint(backbone, device=device)
    return load_model(backbone)


class WCDPolicy(PreTrainedPolicy):
    """WCD's planner as a LeRobot policy: N candidates per chunk, the chosen one served one
    action per ``select_action``, and the observations while it runs auditing it."""

    config_class = WCDConfig
    name = "wcd"

    def __init__(self, config: WCDConfig, **kwargs: Any) -> None:
        super().__init__(config)
        from wcd.planner import PlannerConfig

        self.config: WCDConfig = config
        if config.threads > 0:
            torch.set_num_threads(config.threads)
        wam = load_backbone(config.backbone, config.device)
        planner = PlannerConfig(
            n_candidates=config.n_candidates,
            # one candidate has nothing to rank: the base policy computes no scores (as Base
            # in wcd eval: the random pick of one)
            selector="random" if config.n_candidates == 1 else config.selector,  # type: ignore[arg-type]
            seed=config.seed,
            predictor_update=config.predictor_update,  # type: ignore[arg-type]
        )
        self.wcd = LeRobotPlanner(
            wam,
            planner,
            # a backbone of named tasks (TinyWAM) resolves the batch's text to one; a prompted
            # one (LingBot-VA) takes the text itself
            task_resolver(tuple(wam.tasks), lerobot_task_descriptions())
            if hasattr(wam, "tasks")
            else str.strip,
            resize=config.resize_images,
        )

    def get_optim_params(self) -> list[torch.nn.Parameter]:
        return []

    def reset(self) -> None:
        self.wcd.reset()

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict | None]:
        raise NotImplementedError(
            "WCD trains nothing through LeRobot: the backbone stays frozen (train it with "
            "wcd train) and the online predictor learns while it plans"
        )

    def predict_action_chunk(self, batch: dict[str, Any], **kwargs: Any) -> torch.Tensor:
        return self.wcd.predict_action_chunk(batch)

    def select_action(self, batch: dict[str, Any], **kwargs: Any) -> torch.Tensor:
        return self.wcd.select_action(batch)
