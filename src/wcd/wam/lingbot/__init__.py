"""LingBot-VA behind the backbone protocol: N candidates over one shared history.

LingBot-VA (Robbyant/lingbot-va, Apache-2.0) is installed separately; this package imports its
model code from the folder named by ``WCD_LINGBOT_SRC`` (a checkout of the repository) and never
contains any of it.

    wam = LingBotWAM(transformer, vae, text_encoder, LingBotConfig())   # any WanTransformer3DModel
    planner = Planner(wam, PlannerConfig(n_candidates=8))

How the protocol maps onto LingBot-VA's inference (`wan_va_server.VA_Server`):

- **History.** LingBot-VA keeps a KV cache inside every self-attention layer and writes into it
  in place. Here the cache is ours and functional: per layer, the keys (after RoPE) and values of
  every committed token, ``[G, T, heads, head_dim]`` with G = 2 rows (prompt, empty prompt) when
  video guidance is on, else 1. `commit` returns a new cache; nothing is ever written in place,
  so the video velocity is differentiable in x with no side effect (the divergence's VJPs).
- **Sharing.** The N candidates' queries attend to the shared history without copying it N
  times: the history part of the attention is computed with the candidates folded into the query
  axis, the local part (each candidate's own tokens) per candidate, and the two are merged with
  their log-sum-exp weights. That is exactly a softmax over [history, local] keys, the attention
  LingBot-VA computes over its valid cache slots.
- **Video flow.** ``v = v_uncond + g (v_cond - v_uncond)`` over a [cond x N, uncond x N] batch,
  t = 1000 sigma for every frame of the chunk, 3-D RoPE positions continuing the history.
- **Action flow.** `prepare_actions` runs the clean imagined video of every candidate through
  the transformer once (t = 0) and keeps its keys and values as that candidate's local context:
  LingBot-VA's "predicted video written to the cache during the action pass", per candidate and
  dropped afterwards. Actions are [L = F * N_per_frame, A] in the model's normalized space, A =
  the active channels.
- **Encoding.** LingBot-VA streams its causal VAE through an episode (`WanVAEStreamingWrapper`):
  every causal convolution keeps the last frames it saw, so a chunk's latents depend on all the
  frames before it. `encode_stream` (the protocol's `StreamingEncoder`) does the same with that
  state kept in the cache: the initial observation alone (one latent frame), then each chunk's
  real frames in one call (4 per latent frame), the cameras batched as LingBot-VA batches them.
  `encode` encodes frames as the start of a fresh episode and keeps no state.
- **First chunk.** As in LingBot-VA, the initial observation is no history of its own: `commit`
  holds its latent as frame 0 of the first chunk, which enters every pass of that chunk clean
  (t = 0), and the first action frame is held at zero the same way. WCD owns the Euler loops, so
  a held frame gets the velocity that lands on it, (x - z) / sigma. The first chunk thus brings
  F - 1 new latent frames; `encode_stream` puts the held one in front of them so that the real
  chunk lines up with the imagined one, and `commit` writes the whole chunk at frames 0..F-1
  (`_compute_kv_cache`'s ``init_latent`` in front of the encoded key frames).
- **Commit.** Real latents are run through the transformer at t = 0 and their keys and values
  appended, then the executed actions (`compute_kv_cache`'s order: video, then action). Real
  observations replace the imagination. The oldest tokens beyond the attention window drop.

Difference from LingBot-VA's server, on purpose: action guidance above 1 doubles the action
batch, at 1 it runs the prompt branch only.

LeRobot 0.6 ships a port of LingBot-VA (`lerobot.policies.lingbot_va`): `lingbot_from_lerobot`
wraps its `LingBotVAPolicy` with the same adapter, the helpers taken from LeRobot instead of
the checkout (`lerobot`); `lingbot_from_lerobot_checkpoint` loads a LeRobot checkpoint folder
with its action quantiles.

The modules: `source` (finding and importing the checkout), `config` (`LingBotConfig`),
`attention` (the shared-history attention inside LingBot-VA's layers), `encoder` (the streaming
VAE), `robot` (cameras to canvas, actions to robot units), `cache` (the functional episode
cache), `adapter` (`LingBotWAM`), `loading` (`load_lingbot` from a released checkpoint), `lerobot`
(LeRobot's port).
"""

from wcd.wam.lingbot.adapter import LingBotWAM
from wcd.wam.lingbot.attention import (
    ATTENTION_CHUNK_ELEMENTS,
    LayerContext,
    SharedHistoryAttention,
    shared_history_attention,
)
from wcd.wam.lingbot.cache import LingBotActionCondition, LingBotCache
from wcd.wam.lingbot.config import ROBOTWIN_ACTION_CHANNELS, CameraLayout, LingBotConfig
from wcd.wam.lingbot.encoder import StreamingVAE
from wcd.wam.lingbot.lerobot import (
    lerobot_action_quantiles,
    lerobot_modules,
    lingbot_config_from_lerobot,
    lingbot_from_lerobot,
    lingbot_from_lerobot_checkpoint,
)
from wcd.wam.lingbot.loading import load_lingbot, umt5_text_encoder
from wcd.wam.lingbot.source import ENV_VAR, LingBotModules, import_lingbot, lingbot_source

__all__ = [
    "ATTENTION_CHUNK_ELEMENTS",
    "ENV_VAR",
    "ROBOTWIN_ACTION_CHANNELS",
    "CameraLayout",
    "LayerContext",
    "LingBotActionCondition",
    "LingBotCache",
    "LingBotConfig",
    "LingBotModules",
    "LingBotWAM",
    "SharedHistoryAttention",
    "StreamingVAE",
    "import_lingbot",
    "lerobot_action_quantiles",
    "lerobot_modules",
    "lingbot_config_from_lerobot",
    "lingbot_from_lerobot",
    "lingbot_from_lerobot_checkpoint",
    "lingbot_source",
    "load_lingbot",
    "shared_history_attention",
    "umt5_text_encoder",
]
