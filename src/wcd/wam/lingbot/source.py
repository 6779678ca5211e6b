"""Finding LingBot-VA's checkout and importing the parts of its model code the adapter uses."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import sys
import types
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torch import Tensor

ENV_VAR = "WCD_LINGBOT_SRC"
"""Environment variable naming a checkout of github.com/Robbyant/lingbot-va."""


def lingbot_source(path: str | os.PathLike[str] | None = None) -> Path | None:
    """The LingBot-VA checkout (`path`, else $WCD_LINGBOT_SRC) if it holds the model code."""
    root = path if path is not None else os.environ.get(ENV_VAR)
    if not root:
        return None
    root = Path(root)
    return root if (root / "wan_va" / "modules" / "model.py").is_file() else None


def _load_file(name: str, path: Path) -> types.ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@contextlib.contextmanager
def _flash_attn_stub() -> Iterator[None]:
    """LingBot-VA's model file imports flash-attn at module load even when attention runs through
    torch SDPA. Without flash-attn, offer a stand-in for the import only (calling it raises), and
    take it out of sys.modules afterwards so that nothing else mistakes it for the real one."""
    if importlib.util.find_spec("flash_attn") or importlib.util.find_spec("flash_attn_interface"):
        yield
        return
    stub = types.ModuleType("flash_attn")

    def flash_attn_func(*args: Any, **kwargs: Any) -> Any:
        raise RuntimeError("flash-attn is not installed; build the model with attn_mode='torch'")

    stub.flash_attn_func = flash_attn_func  # type: ignore[attr-defined]
    sys.modules["flash_attn"] = stub
    try:
        yield
    finally:
        sys.modules.pop("flash_attn", None)


@dataclass(frozen=True)
class LingBotModules:
    """The parts of LingBot-VA the adapter uses (imported from the user's checkout)."""

    model: types.ModuleType
    """wan_va/modules/model.py: WanTransformer3DModel, WanAttention, ..."""
    get_mesh_id: Callable[..., Tensor]
    """wan_va/utils/utils.py: 3-D RoPE grid ids of a video or action chunk."""
    data_seq_to_patch: Callable[..., Tensor]
    """wan_va/utils/utils.py: video output tokens -> [B, C, F, H, W]."""
    source: Path


_MODULES: dict[Path, LingBotModules] = {}


def import_lingbot(path: str | os.PathLike[str] | None = None) -> LingBotModules:
    """Import LingBot-VA's model and helpers from its checkout (needs diffusers and einops).

    The files are loaded by path, not as the `wan_va` package, whose __init__ chain pulls in
    transformers, the text encoder and distributed set-up that the adapter does not need.
    """
    root = lingbot_source(path)
    if root is None:
        raise ImportError(
            f"LingBot-VA's source was not found: set {ENV_VAR} to a checkout of "
            "github.com/Robbyant/lingbot-va (the folder holding wan_va/)"
        )
    if root not in _MODULES:
        with _flash_attn_stub():
            model = _load_file("wcd_lingbot_va_model", root / "wan_va" / "modules" / "model.py")
        utils = _load_file("wcd_lingbot_va_utils", root / "wan_va" / "utils" / "utils.py")
        _MODULES[root] = LingBotModules(
            model=model,
            get_mesh_id=utils.get_mesh_id,
            data_seq_to_patch=utils.data_seq_to_patch,
            source=root,
        )
    return _MODULES[root]
