"""The client, under its former name: it is `wcd_client.client` (the `wcd-client`
distribution, which installs without torch)."""

from __future__ import annotations

from wcd_client.client import PolicyClient, ServerError

__all__ = ["PolicyClient", "ServerError"]
